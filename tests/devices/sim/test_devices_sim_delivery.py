"""Delivery of the simulated device (FTDI-like bursts, latency spikes) and its ground truth;
the `armtrack devices` listing; the live status line. What needs the real serial path (bursts
arriving through a pty, a pty that fills) is ``realtime``; spikes, motion swaps and the device
clock run on the virtual clock (``devices.sim.loop``)."""

import time

import numpy as np
import pytest

from app.cli import main
from app.recording.recorder import DeviceStatus
from devices.base import StreamConfig, open_device
from devices.sim import PlaybackMotion, SimSettings
from devices.sim.loop import VirtualClock, open_loop_device
from devices.xbus.decode import decode_bytes


def stream(seconds, *, virtual=False, **settings):
    """Stream a simulated MTi at 1000 Hz for ``seconds``: over a pty in real time, or with
    ``virtual`` on the virtual clock and in-memory link (``devices.sim.loop``)."""
    if virtual:
        clock = VirtualClock()
        dev = open_loop_device("burst", SimSettings(boot_mode="config", **settings), clock=clock)
    else:
        dev = open_device("sim:burst", boot_mode="config", **settings)
    reads = []
    try:
        dev.configure(StreamConfig(rate_hz=1000))
        if virtual:
            clock.hold()
            dev.start()
            clock.run_for(seconds)
            reads = dev.read(0.0)
        else:
            dev.start()
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                reads += dev.read(0.05)
        truth = dev.simulator.truth()
    finally:
        dev.close()
    data = b"".join(b.data for b in reads)
    ends = np.cumsum([len(b.data) for b in reads])
    t_read = np.array([b.t_host_ns for b in reads])
    s = decode_bytes(data).devices[0xFF]
    frame_end = s.offset + (len(data) // max(len(s), 1))  # all frames have the same size here
    received = t_read[np.searchsorted(ends, frame_end, side="left")]
    idx = np.searchsorted(truth["counter"], s.packet_counter)
    latency_ms = (received - truth["t_host_ns"][idx]) / 1e6
    return reads, s, latency_ms, truth


@pytest.mark.realtime  # over a pty: the real serial path delivers the bursts
def test_bursts_like_an_ftdi_latency_timer():
    reads, s, latency_ms, truth = stream(1.5, burst_ms=16.0)
    t = np.array([b.t_host_ns for b in reads]) / 1e6
    gaps = np.diff(t)
    big = gaps[gaps > 2.0]
    assert np.median(big) > 12.0  # bytes come every ~16 ms, not continuously
    frames_per_burst = len(s) / len(big)
    assert 10 <= frames_per_burst <= 25
    assert latency_ms.min() > 0
    assert 4.0 < np.median(latency_ms) < 30.0  # on average half a burst late, plus scheduling
    assert np.all(np.diff(truth["t_host_ns"]) > 0)
    assert np.all(np.diff(s.packet_counter) == 1)


def test_latency_spikes():
    _, s, latency_ms, _ = stream(
        2.0, virtual=True, burst_ms=16.0, spike_prob=0.3, spike_max_ms=50.0, seed=3
    )
    assert np.all(np.diff(s.packet_counter) == 1)  # delayed, never lost or reordered
    assert latency_ms.max() > 35.0
    assert np.percentile(latency_ms, 10) < 16.0 + 1.0  # within a burst (+ one 1 ms step)
    assert latency_ms.min() >= 0.0


def test_devices_command_without_hardware(capsys):
    assert main(["devices"]) == 0
    out = capsys.readouterr().out
    assert "no Xsens hardware found" in out and "sim:NAME" in out
    assert main(["devices", "--json"]) == 0
    assert '"kind": "sim"' in capsys.readouterr().out


def test_status_line_warns_when_a_device_falls_silent():
    st = DeviceStatus("upper", "upper", last_data_mono=100.0)
    assert "SILENT" not in st.line(100.5)
    assert "SILENT 3s" in st.line(103.0)
    st.connected = False
    assert "DISCONNECTED" in st.line(103.0)


def test_motion_source_is_swapped_while_streaming():
    clock = VirtualClock()
    dev = open_loop_device("swap", SimSettings(boot_mode="config"), clock=clock)

    def collect(seconds):
        clock.run_for(seconds)
        return b"".join(b.data for b in dev.read(0.0))

    data = bytearray()
    try:
        dev.configure(StreamConfig(rate_hz=200))
        clock.hold()
        dev.start()
        data += collect(0.5)
        n_before = len(decode_bytes(bytes(data)).devices[0xFF])
        acc = np.tile([1.0, 2.0, 3.0], (50, 1))
        dev.simulator.set_motion(PlaybackMotion(200.0, acc, np.zeros((50, 3)), loop=True))
        data += collect(0.5)
    finally:
        dev.close()
    s = decode_bytes(bytes(data)).devices[0xFF]
    assert np.all(np.diff(s.packet_counter) == 1)  # no interruption
    assert np.allclose(s.acc[:n_before], [0, 0, 9.81], atol=1e-5)  # swapped between reads
    assert np.allclose(s.acc[-20:], [1, 2, 3])


def test_sample_time_fine_follows_the_device_clock():
    _, s, _, truth = stream(1.0, virtual=True, drift_ppm=300.0, offset_s=7.25)
    idx = np.searchsorted(truth["counter"], s.packet_counter)
    assert np.allclose(s.sample_time_fine / 1e4, truth["device_s"][idx], atol=1e-4)
    assert truth["device_s"][0] > 7.25
    # device seconds per host second = 1 + drift
    slope = np.polyfit(truth["t_host_ns"] / 1e9, truth["device_s"], 1)[0]
    assert abs(slope - (1 + 300e-6)) < 1e-7


@pytest.mark.realtime  # a pty that nobody reads fills up in real time
def test_unread_bytes_overflow_is_counted():
    from devices.sim import SimulatedMTi

    settings = SimSettings(boot_mode="measurement", boot_rate_hz=1000, buffer_limit=4096)
    with SimulatedMTi("unread", settings) as sim:
        time.sleep(0.6)  # nobody reads the port: the pty fills, then the device's buffer
        st = sim.status()
    assert st["overflow_bytes"] > 0
    assert st["frames_sent"] >= 400
