"""``sim``: simulated Xsens MTi devices, reached through the unchanged ``xsens-serial`` path.

``open("sim:upper", drift_ppm=35, ...)`` starts a ``devices.sim.SimulatedMTi`` on its own pty
and opens that pty with pyserial and the same handshake as real hardware; the returned device
has ``.simulator`` for motion and faults, and closing it also stops the simulator.

``open("sim:master", sensors=2, motions=[upper, forearm])`` starts a
``devices.sim.master.SimulatedMaster`` instead (an Xbus-Master-style bus master with that many
sensors on bus ids 1..N, one clock and one shared frame counter) and returns an
``XbusMasterDevice`` (``devices.plugins.xbus_master``) for it.

``open("sim:upper", clock=VirtualClock())`` puts the simulator on that virtual clock and an
in-memory link instead (``devices.sim.loop``: the same simulator and device code, no pty, no
thread; the device's ``host_clock`` is the clock, on which the recording then runs). With the
environment variable ``ARMTRACK_SIM_CLOCK=virtual`` every ``sim:`` device of the process opened
without a clock shares one virtual clock: tests run ``armtrack calibrate --sim`` or
``armtrack record --sim`` as a subprocess (where a signal is the point) on it
(docs/developer/testing.md). Users never set it: their simulated devices run in real time.
"""

from __future__ import annotations

import dataclasses
import os
import threading
import zlib
from typing import Any

from devices.base import DeviceInfo, DevicePlugin
from devices.errors import DeviceError
from devices.plugins.xbus_master import XbusMasterDevice
from devices.plugins.xsens_device import XsensDevice
from devices.plugins.xsens_serial import SerialTransport
from devices.sim import SimSettings, SimulatedMTi
from devices.sim.master import SimulatedMaster

__all__ = ["SimDevice", "SimMasterDevice", "SimPlugin", "sim_device_id"]

_SETTING_NAMES = {f.name for f in dataclasses.fields(SimSettings)}
CLOCK_ENV = "ARMTRACK_SIM_CLOCK"  #: "virtual": the process's sim: devices on one virtual clock
_shared: dict[str, Any] = {}
_shared_lock = threading.Lock()


def _process_clock() -> Any:
    """The virtual clock of every ``sim:`` device of this process when ``ARMTRACK_SIM_CLOCK``
    is ``virtual``, else None (real time over ptys)."""
    mode = os.environ.get(CLOCK_ENV, "")
    if mode != "virtual":
        if mode:
            raise DeviceError(f"{CLOCK_ENV}={mode!r}: use 'virtual' or leave it unset")
        return None
    from devices.sim.loop import VirtualClock

    with _shared_lock:
        return _shared.setdefault("clock", VirtualClock())


def sim_device_id(name: str) -> int:
    """A stable device id for a simulated device name (0x037xxxxx like an MTi-600)."""
    return 0x03700000 | (zlib.crc32(name.encode()) & 0xFFFFF)


class SimDevice(XsensDevice):
    """An ``XsensDevice`` talking to its own simulator; ``close`` stops both."""

    simulator: SimulatedMTi

    def close(self) -> None:
        super().close()
        self.simulator.close()


class SimMasterDevice(XbusMasterDevice):
    """An ``XbusMasterDevice`` talking to its own simulated master; ``close`` stops both."""

    simulator: SimulatedMaster

    def close(self) -> None:
        super().close()
        self.simulator.close()


class SimPlugin(DevicePlugin):
    name = "sim"

    def discover(self) -> list[DeviceInfo]:
        return [
            DeviceInfo(
                plugin=self.name,
                address="sim:NAME",
                description="simulated Xsens MTi on a pseudo-terminal (any NAME)",
                kind="sim",
            )
        ]

    def handles(self, address: str) -> bool:
        return address == "sim" or address.startswith("sim:")

    def open(self, address: str, **options: Any) -> SimDevice:
        """Options: any ``SimSettings`` field (``drift_ppm``, ``offset_s``, ``burst_ms``, ...),
        or ``settings=SimSettings(...)``; ``motion`` (a motion source); ``folder`` for the pty
        symlink; ``handshake_timeout``. ``sensors=N`` (1..32) makes it a bus master with N
        sensors (``master=True``: 2); ``motions`` then gives one motion source per sensor (bus
        order). ``clock``: a ``devices.sim.loop.VirtualClock`` to run on (in memory) instead of
        a pty in real time."""
        name = address.split(":", 1)[1] if ":" in address else "sim"
        settings = options.pop("settings", None)
        given = {k: options.pop(k) for k in list(options) if k in _SETTING_NAMES}
        if settings is None:
            given.setdefault("device_id", sim_device_id(name))
            settings = SimSettings(**given)
        elif given:
            settings = dataclasses.replace(settings, **given)
        motion = options.pop("motion", None)
        sensors = options.pop("sensors", None)
        if sensors is None and options.pop("master", False):
            sensors = 2
        clock = options.pop("clock", None) or _process_clock()
        if clock is not None:
            from devices.sim.loop import open_loop_device

            return open_loop_device(
                name,
                settings,
                motion,
                clock=clock,
                sensors=int(sensors or 0),
                motions=options.pop("motions", None),
                handshake_timeout=float(options.get("handshake_timeout", 2.0)),
                label=options.get("label") or name,
                device_class=SimMasterDevice if sensors else SimDevice,
                address=address,
                plugin_name=self.name,
            )
        if sensors is not None:
            sim: SimulatedMTi = SimulatedMaster(
                name,
                settings,
                options.pop("motions", None),
                sensors=int(sensors),
                folder=options.get("folder"),
            )
            device_class: type[XsensDevice] = SimMasterDevice
        else:
            sim = SimulatedMTi(name, settings, motion, folder=options.get("folder"))
            device_class = SimDevice
        try:
            transport = SerialTransport(sim.path, 115200)

            def reopen() -> SerialTransport:
                return SerialTransport(sim.path, settings.baud)

            dev = device_class(
                transport,
                name=options.get("label") or name,
                address=address,
                plugin_name=self.name,
                handshake_timeout=float(options.get("handshake_timeout", 2.0)),
                reopen=reopen,
                simulator=sim,
            )
        except BaseException:
            sim.close()
            raise
        return dev
