"""The device simulator on a virtual clock and an in-memory link (``devices.sim.loop``).

The real device code (``XsensDevice``: handshake, configuration, reader thread, decoding) talks
to the real simulator (protocol, clock, FTDI-like delivery, faults); only the port and the
passing of time are virtual. So these tests run faster than real time, give the same bytes and
times on every run, and their bounds do not depend on the machine's load: receive times are
exactly the simulated release times. What needs a real serial port stays in the pty tests
(``test_devices_xsens_serial``, ``test_devices_sim_delivery``, ``test_timesync_sim``).
"""

from __future__ import annotations

import numpy as np
import pytest

from devices.base import StreamConfig
from devices.errors import DeviceDisconnected, DeviceError, DeviceTimeout
from devices.sim import SimSettings
from devices.sim.loop import LoopLink, LoopTransport, VirtualClock, open_loop_device
from devices.timesync import receive_times, sync_device
from devices.xbus import MID, decode_bytes


def _stream(dev, clock: VirtualClock, seconds: float) -> tuple[bytes, np.ndarray, np.ndarray]:
    """Run the held ``clock`` ``seconds`` on and read what ``dev`` got meanwhile: (bytes, read
    end offsets, read times s)."""
    clock.run_for(seconds)
    chunks, ends, times = [], [], []
    n = None
    for b in dev.read(0.0):
        assert n is None or b.offset == n  # nothing lost or reordered between reads
        chunks.append(b.data)
        n = b.offset + len(b.data)
        ends.append(n)
        times.append(b.t_host_ns / 1e9)
    if ends:  # offsets in the bytes returned
        ends = [e - (ends[0] - len(chunks[0])) for e in ends]
    return b"".join(chunks), np.asarray(ends), np.asarray(times)


def _start(dev, clock: VirtualClock, rate_hz: int = 100) -> None:
    dev.configure(StreamConfig(rate_hz=rate_hz))
    clock.hold()
    dev.start()


def _frames(data: bytes, ends: np.ndarray, times: np.ndarray):
    """Decoded MTData2 samples of the stream and the receive time of each frame."""
    smp = decode_bytes(data).devices[0xFF]
    raw = np.frombuffer(data, np.uint8)
    frame_end = smp.offset + raw[smp.offset + 3].astype(np.int64) + 5  # MTData2: short frames
    keep = np.asarray(smp.mid) == MID.MTData2
    return smp, keep, receive_times(frame_end, ends, times)


@pytest.mark.parametrize(
    "boot", [dict(boot_mode="config"), dict(boot_mode="wakeup"),
             dict(boot_mode="measurement"), dict(boot_mode="measurement", ignore_gotoconfig=3)],
    ids=["config", "wakeup", "measurement", "ignores-gotoconfig"],
)  # fmt: skip
def test_handshake_in_every_boot_mode(boot):
    clock = VirtualClock()
    dev = open_loop_device("upper", SimSettings(device_id=0x03704321, **boot), clock=clock)
    try:
        assert dev.identity.device_id == "03704321"
        assert dev.identity.product_code == "MTi-630-8A1G6"
        assert clock.now() - 1000.0 < 1.0  # virtual seconds: GoToConfig every 50 ms at most 4x
        got = dev.configure(StreamConfig(rate_hz=200))
        assert got.rate_hz == 200
    finally:
        dev.close()


def test_boot_into_measurement_ignoring_first_gotoconfigs():
    clock = VirtualClock()
    settings = SimSettings(boot_mode="measurement", ignore_gotoconfig=6, boot_rate_hz=400)
    dev = open_loop_device("busy", settings, clock=clock)
    try:
        sim = dev.simulator
        assert dev.identity.device_id == f"{settings.device_id:08X}"
        assert sim.proto.state == "config"
        assert sim.proto._ignore_left == 0  # all six were ignored, the seventh acked
        assert sim.proto._boots == 1  # without a Reset
    finally:
        dev.close()


def test_device_ignoring_gotoconfig_forever_is_reset():
    clock = VirtualClock()
    settings = SimSettings(boot_mode="measurement", ignore_gotoconfig=10_000)
    dev = open_loop_device("stubborn", settings, clock=clock, bauds=(921600,))
    try:
        assert dev.identity.product_code.startswith("MTi")
        assert dev.simulator.proto._boots == 2  # the handshake fell back to Reset
    finally:
        dev.close()


def test_baud_rate_detection():
    """At the wrong rates the host reads noise (or nothing) and moves on; at 460800 it is
    answered: found after 115200, 921600 and 2000000 were probed, within 0.25 s each."""
    from devices.plugins.xsens_device import STANDARD_BAUDS

    clock = VirtualClock()
    settings = SimSettings(baud=460800, boot_mode="measurement")
    dev = open_loop_device("slow", settings, clock=clock, bauds=STANDARD_BAUDS)
    try:
        assert dev.baud == 460800
        assert clock.now() - 1000.0 < 4 * 0.25 + 0.5
    finally:
        dev.close()


def test_refuses_a_configuration_the_device_changed():
    clock = VirtualClock()
    dev = open_loop_device("odd", SimSettings(boot_mode="config"), clock=clock)
    try:
        with pytest.raises(DeviceError, match="different output configuration"):
            dev.configure(StreamConfig(rate_hz=300))
        with pytest.raises(DeviceError, match="not supported"):
            dev.configure(StreamConfig(rate_hz=100, outputs=("euler_magic",)))
    finally:
        dev.close()


def test_a_silent_device_times_out_in_virtual_time():
    clock = VirtualClock()
    with pytest.raises(DeviceTimeout, match="no answer from the device"):
        open_loop_device("mute", SimSettings(never_answer=True), clock=clock, handshake_timeout=1)
    assert clock.now() - 1000.0 < 2.0


def test_streaming_is_complete_ordered_and_reproducible():
    def run():
        clock = VirtualClock(tick_s=0.004)  # the simulator thread's own step with bursts
        settings = SimSettings(drift_ppm=35, offset_s=2.0, burst_ms=16, spike_prob=0.05, seed=7)
        dev = open_loop_device("forearm", settings, clock=clock)
        _start(dev, clock)
        data, _, times = _stream(dev, clock, 10.0)
        t_end = clock.now()
        dev.stop()
        truth = dev.simulator.truth()
        dev.close()
        return data, times, truth, t_end

    data, times, truth, t_end = run()
    smp, keep, _ = _frames(data, np.zeros(0), np.zeros(0))
    pc = smp.packet_counter[keep]
    assert np.all(np.diff(pc) == 1)  # gapless and in order
    sent = truth["counter"][truth["sent"]]
    # every sample but those still in flight at the end (one burst + one spike + one step)
    in_flight = truth["t_host_ns"][truth["sent"]] / 1e9 > t_end - (0.016 + 0.050 + 0.004)
    assert pc.size >= np.count_nonzero(~in_flight) > 950
    assert np.array_equal(pc, sent[: pc.size] & 0xFFFF)
    again, times2, _, _ = run()
    assert again == data and np.array_equal(times, times2)  # same seed: same bytes, same times


def test_receive_times_are_the_simulated_delivery():
    """With 16 ms bursts and 5 % spikes of up to 50 ms, every frame arrives after it was
    sampled and at most one burst + one spike + one step later; nothing else adds delay."""
    clock = VirtualClock(tick_s=0.004)
    settings = SimSettings(burst_ms=16, spike_prob=0.05, spike_max_ms=50, seed=1)
    dev = open_loop_device("upper", settings, clock=clock)
    _start(dev, clock)
    data, ends, times = _stream(dev, clock, 15.0)
    dev.stop()
    truth = dev.simulator.truth()
    dev.close()
    smp, keep, rx = _frames(data, ends, times)
    ok = keep & np.isfinite(rx)
    sampled = dict(zip(truth["counter"] & 0xFFFF, truth["t_host_ns"] / 1e9, strict=False))
    t_true = np.array([sampled[int(c)] for c in smp.packet_counter_raw[ok]])
    latency = rx[ok] - t_true
    assert latency.min() >= 0.0
    assert latency.max() <= 0.016 + 0.050 + 0.004 + 1e-9
    assert np.mean(latency > 0.020) < 0.10  # spikes are the exception


def test_drift_within_2_ppm_after_60_s_end_to_end():
    """The 2 ppm after 60 s criterion through the whole device path: handshake, reader thread,
    decoder, receive times, ``sync_device``. The converter's 16 ms latency timer runs on its own
    (each interval up to 2 ms longer) and the host wakes an exponential 0.3 ms late, as in
    ``bench/bench_timesync.py``'s synthetic streams. (With an exactly periodic timer at a rate
    commensurate with the samples, 16 ms against 10 ms, the lower envelope of the latency drifts
    with the device clock and the drift estimate aliases towards 0: a real timer is not locked
    to the host's clock, and over ptys the host's scheduling breaks the lock.) Over ptys the
    host's own latency drift blurs this (see test_timesync_sim); here nothing real is timed."""
    errors = []
    for seed, drift in ((11, 35.0), (12, -40.0)):
        clock = VirtualClock(tick_s=0.001)
        settings = SimSettings(drift_ppm=drift, offset_s=0.5, burst_ms=16, burst_jitter_ms=2.0,
                               spike_prob=0.02, spike_max_ms=50, seed=seed)  # fmt: skip
        dev = open_loop_device(f"d{seed}", settings, clock=clock, os_delay_ms=0.3)
        _start(dev, clock)
        data, ends, times = _stream(dev, clock, 65.0)
        dev.stop()
        dev.close()
        smp, keep, rx = _frames(data, ends, times)
        ok = keep & np.isfinite(rx)
        ds = sync_device(rx[ok], counter=smp.packet_counter_raw[ok],
                         sample_time_fine=smp.sample_time_fine_raw[ok], rate_hz=100)  # fmt: skip
        rep = ds.report()
        assert rep.segments == 1 and rep.gaps == 0
        assert abs(rep.drift_ppm - drift) <= rep.drift_uncertainty_ppm
        errors.append(rep.drift_ppm - drift)
    print(f"drift errors after 65 s: {', '.join(f'{e:+.2f}' for e in errors)} ppm")
    assert max(abs(e) for e in errors) < 2.0  # measured +0.72 and -0.70, the same every run


def test_faults_drop_corrupt_and_disconnect():
    clock = VirtualClock()
    dev = open_loop_device("upper", SimSettings(seed=2), clock=clock)
    _start(dev, clock)
    sim = dev.simulator
    before, _, _ = _stream(dev, clock, 1.0)
    sim.drop_frames(5)
    data, _, _ = _stream(dev, clock, 1.0)
    sim.corrupt(3)
    after, _, _ = _stream(dev, clock, 1.0)
    dec = decode_bytes(before + data + after)
    steps = np.diff(dec.devices[0xFF].packet_counter)
    # the 5 dropped samples are one gap; the 3 corrupted frames (the next 3) are rejected: another
    assert sorted(steps[steps != 1] - 1) == [3, 5]
    assert dec.bad_bytes > 0 and dec.rejected_frames >= 3
    assert sim.stats["dropped_frames"] == 5 and sim.stats["corrupted_bytes"] == 3
    sim.disconnect(0.5)
    with pytest.raises(DeviceDisconnected):
        for _ in range(10):
            dev.read(0.05)
    assert not dev.reconnect()  # still unplugged
    while not sim.link.connected:
        clock.advance(0.01)  # nobody reads: the test moves the time
    assert dev.reconnect()  # handshake and configuration again, streaming again
    data, _, _ = _stream(dev, clock, 0.5)
    assert len(decode_bytes(data).devices[0xFF].packet_counter) >= 45
    dev.close()


def test_loop_link_is_a_port_that_can_vanish():
    clock = VirtualClock()
    link = LoopLink("x")
    t = LoopTransport(link, clock)
    t.write(b"abc")
    assert link.read() == b"abc" and link.read() == b""
    link.write(b"hello")
    assert t.read(0.1) == b"hello"
    t0 = clock.now()
    assert t.read(0.1) == b""  # nothing there: the timeout passes in virtual time
    assert clock.now() - t0 == pytest.approx(0.1, abs=1e-9)
    link.disconnect()
    with pytest.raises(OSError):
        t.read(0.1)
    with pytest.raises(OSError):
        LoopTransport(link, clock)  # unplugged: nothing to open
    link.connect()
    with pytest.raises(OSError, match="replugged"):
        t.read(0.1)  # the old handle is stale after a replug, as with a real port
    assert LoopTransport(link, clock).read(0.0) == b""


def test_an_answer_that_arrived_by_the_deadline_counts():
    """A host busy elsewhere past the handshake's 0.25 s probe (here: for 0.3 s right after
    each message it sends, while the device answers) still finds the device: what arrived by
    the deadline is read before the handshake gives up. (Under load the pty tests saw "no
    answer from the device" from this: the check of the deadline came before the read.)"""
    from devices.plugins.xsens_device import XsensDevice
    from devices.sim import SimulatedMTi

    clock = VirtualClock()
    link = LoopLink("busy-host")
    sim = SimulatedMTi("busy-host", SimSettings(boot_mode="config"), start=False, link=link,
                       clock=clock.now)  # fmt: skip
    clock.attach(sim)

    class BusyHost(LoopTransport):
        sent = False

        def write(self, data: bytes) -> None:
            super().write(data)
            self.sent = True

        def read(self, timeout: float) -> bytes:
            if self.sent:  # descheduled after sending: the device answers meanwhile
                self.sent = False
                clock.advance(0.3)
                return b""
            return super().read(timeout)

    dev = XsensDevice(BusyHost(link, clock), name="busy-host", address=link.path,
                      plugin_name="sim-loop", bauds=None, clock_ns=clock.now_ns)  # fmt: skip
    try:
        assert dev.identity.product_code.startswith("MTi")
    finally:
        dev.close()
