"""The xsens-serial plugin (pyserial, unchanged) against simulated MTi devices on ptys.

What needs a real serial port: the handshake through pyserial, streaming, a port that vanishes
and comes back, port names. The protocol itself (boot modes, ignored GoToConfigs, the Reset
fallback, baud rate detection, refused configurations, time-outs) is tested on the virtual
clock (``tests/devices/sim/test_devices_sim_loop.py``). The simulator runs in real time here,
on a thread that competes with the machine's load, so these tests assert what the method
guarantees (every frame sent arrives, in order, unchanged), never how many arrive per second.
"""

import time

import numpy as np
import pytest

from devices.base import StreamConfig, load_plugins, open_device
from devices.errors import DeviceDisconnected, DeviceError, DeviceTimeout
from devices.plugins.xsens_device import XsensDevice
from devices.plugins.xsens_serial import XsensSerialPlugin, is_xsens_port
from devices.sim import SimSettings, SimulatedMTi
from devices.xbus.decode import decode_bytes


def open_serial(sim: SimulatedMTi, **opts) -> XsensDevice:
    return XsensSerialPlugin().open(sim.path, name=sim.name, **opts)


def collect(dev, frames: int, hang_s: float = 60.0) -> bytes:
    """Read until ``frames`` inertial frames have arrived (however long the loaded machine
    takes; ``hang_s`` real seconds only guard against a hang); returns the bytes read."""
    out = bytearray()
    got = 0
    t_end = time.monotonic() + hang_s
    while got < frames:
        assert time.monotonic() < t_end, f"only {got} of {frames} frames in {hang_s} s"
        for b in dev.read(0.05):
            out += b.data
            if b.samples is not None:
                got += sum(len(s) for s in b.samples.devices.values())
    return bytes(out)


def test_plugins_are_registered_as_entry_points():
    plugins = load_plugins()
    assert {"xsens-serial", "xsens-usb", "sim"} <= set(plugins)
    assert is_xsens_port(0x2639, 0x0100) and is_xsens_port(0x0403, 0xD38B)
    assert not is_xsens_port(0x0403, 0x6001)


@pytest.mark.parametrize("boot", ["wakeup", "config"])
def test_handshake_identity_and_streaming(boot):
    with SimulatedMTi("dev", SimSettings(boot_mode=boot, device_id=0x0370ABCD)) as sim:
        dev = open_serial(sim)
        try:
            assert dev.identity.device_id == "0370ABCD"
            assert dev.identity.product_code == "MTi-630-8A1G6"
            assert dev.identity.firmware == "1.8.2"
            assert dev.header[:4] == bytes((0xFA, 0xFF, 0x0D, 118))
            dev.configure(StreamConfig(rate_hz=200))
            dev.start()
            data = collect(dev, 200)
        finally:
            dev.close()
        truth = sim.truth()
    s = decode_bytes(data).devices[0xFF]
    assert len(s) >= 200
    # every frame the simulator sent from the first one read on, in order, unchanged
    sent = truth["counter"][truth["sent"]] & 0xFFFF
    first = int(np.flatnonzero(sent == s.packet_counter_raw[0])[0])
    assert np.array_equal(s.packet_counter_raw, sent[first : first + len(s)])
    assert np.allclose(s.acc, [0, 0, 9.81], atol=1e-5)


def test_baud_rate_detection_through_pyserial():
    with SimulatedMTi("slow", SimSettings(baud=460800, boot_mode="measurement")) as sim:
        dev = open_serial(sim)
        try:
            assert dev.baud == 460800
        finally:
            dev.close()


def test_never_answering_device_times_out_clearly():
    """(How long it takes is asserted in virtual time, test_devices_sim_loop.)"""
    with SimulatedMTi("mute", SimSettings(never_answer=True)) as sim:
        with pytest.raises(DeviceTimeout) as exc:
            open_serial(sim, bauds=(115200, 921600))
    msg = str(exc.value)
    assert "mute" in msg and "no answer" in msg and "921600" in msg and "\n" not in msg


@pytest.mark.parametrize("port", ["/dev/does-not-exist-armtrack", "", "/tmp"])
def test_bad_port_names(port):
    with pytest.raises(DeviceError) as exc:
        XsensSerialPlugin().open(port)
    assert "\n" not in str(exc.value) and (port in str(exc.value) or "empty" in str(exc.value))


def test_open_device_picks_the_plugin():
    with pytest.raises(DeviceError, match="no device plugin named"):
        open_device("x", plugin="nope")
    dev = open_device("sim:picked", boot_mode="config")
    try:
        assert dev.plugin_name == "sim" and dev.simulator.name == "picked"
    finally:
        dev.close()


def test_disconnect_is_reported_and_reconnect_resumes():
    dev = open_device("sim:cable", boot_mode="config")
    sim = dev.simulator
    try:
        dev.configure(StreamConfig(rate_hz=100))
        dev.start()
        first = collect(dev, 31)
        sim.disconnect()
        with pytest.raises(DeviceDisconnected, match="cable"):
            for _ in range(40):
                dev.read(0.05)
        assert not dev.reconnect()  # still unplugged
        sim.reconnect()
        assert dev.reconnect()
        second = collect(dev, 31)
    finally:
        dev.close()
    a = decode_bytes(first).devices[0xFF].packet_counter_raw
    b = decode_bytes(second).devices[0xFF].packet_counter_raw
    assert len(a) > 30 and len(b) > 30
    assert b[0] > a[-1]  # the device kept counting while unplugged: the gap is visible


def test_serial_discovery_by_usb_ids(monkeypatch):
    import serial.tools.list_ports

    from devices.plugins import xsens_serial

    class Port:
        def __init__(self, device, vid, pid, description):
            self.device, self.vid, self.pid, self.description = device, vid, pid, description
            self.product, self.serial_number = None, "SN" + device[-1]

    ports = [
        Port("/dev/ttyUSB0", 0x0403, 0xD38B, "MTi USB converter"),
        Port("/dev/ttyACM0", 0x2639, 0x0300, "MTi-630"),
        Port("/dev/ttyUSB1", 0x0403, 0x6001, "some other FTDI cable"),
        Port("/dev/ttyS0", None, None, "n/a"),
    ]
    monkeypatch.setattr(serial.tools.list_ports, "comports", lambda: ports)
    found = xsens_serial.XsensSerialPlugin().discover()
    assert [(f.address, f.serial_number) for f in found] == [
        ("/dev/ttyUSB0", "SN0"),
        ("/dev/ttyACM0", "SN0"),
    ]
