"""The recording's clock (``app.recording.clock``): the machine's by default, the devices' when
they run on a virtual clock."""

from __future__ import annotations

import threading
import time

import pytest

from app.recording.clock import SYSTEM_CLOCK, recording_clock
from app.recording.session_writer import SessionWriter
from devices.base import open_device
from devices.errors import DeviceError
from devices.sim.loop import VirtualClock


def test_the_machines_clock_by_default():
    assert recording_clock([]) is SYSTEM_CLOCK
    assert abs(SYSTEM_CLOCK.monotonic_ns() - time.monotonic_ns()) < 1e9
    ev = threading.Event()
    ev.set()
    assert SYSTEM_CLOCK.wait(5.0, ev) is True  # returns at once when the event is set
    SYSTEM_CLOCK.hold()  # nothing to hold


def test_devices_on_a_virtual_clock_are_recorded_on_it(tmp_path):
    clock, other = VirtualClock(), VirtualClock()
    a = open_device("sim:a", boot_mode="config", clock=clock)
    b = open_device("sim:b", boot_mode="config", clock=clock)
    c = open_device("sim:c", boot_mode="config", clock=other)
    try:
        assert a.plugin_name == "sim" and a.address == "sim:a" and a.host_clock is clock
        assert recording_clock([a, b]) is clock
        with pytest.raises(ValueError, match="different clocks"):
            recording_clock([a, c])
        writer = SessionWriter(tmp_path, subject="T1", side="left", software_version="t",
                               clock=clock)  # fmt: skip
        assert writer.t0_mono_ns == clock.now_ns() and writer.t0_wall_ns == clock.time_ns()
        clock.advance(2.5)
        assert writer.t_s() == pytest.approx(2.5)
    finally:
        for d in (a, b, c):
            d.close()


def test_the_environment_puts_sim_devices_on_one_virtual_clock(monkeypatch):
    from devices.plugins import sim

    monkeypatch.setattr(sim, "_shared", {})
    monkeypatch.setenv(sim.CLOCK_ENV, "virtual")
    a = open_device("sim:a", boot_mode="config")
    b = open_device("sim:b", boot_mode="config")
    try:
        assert isinstance(a.host_clock, VirtualClock) and a.host_clock is b.host_clock
    finally:
        a.close()
        b.close()
    monkeypatch.setenv(sim.CLOCK_ENV, "fast")
    with pytest.raises(DeviceError, match="ARMTRACK_SIM_CLOCK='fast'"):
        open_device("sim:c")
