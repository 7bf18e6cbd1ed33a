"""Sensors behind one (simulated) Xbus Master: recorded, read back, aligned.

One in-process recording (``SessionWriter.add_master`` + ``Recorder``, as ``armtrack record``
does it) of a simulated master with two sensors (+40 ppm clock, 16 ms FTDI-like bursts, latency
spikes, its frame counter wrapping after 2.5 s, a still upper arm and a forearm turning at
1 rad/s about z), and one CLI recording (``armtrack record --sim --sim-master``). The bad
mappings are refused by ``app.cli.main`` in-process with one line. Everything runs on the
virtual clock (``devices.sim.loop``: in-memory links; the recorder and session writer on the
same clock), so it is the same on a loaded machine; the master over a real serial port is the
xsens-serial path, tested on ptys in tests/devices/plugins.
"""

from __future__ import annotations

import hashlib
import json
import re

import numpy as np
import pytest

from app.calibration.file import Calibration, SensorCalibration, save_calibration
from app.cli import main
from app.commands.record import SEGMENTS
from app.processing.pipeline import ProcessOptions, process_session
from app.recording.recorder import Recorder
from app.recording.session_writer import SessionWriter, make_session_folder
from app.session.reader import load_session
from app.session.sync import compute_session_sync, session_device_syncs
from devices.base import StreamConfig, open_device
from devices.errors import DeviceError
from devices.sim import Motion, StillMotion
from devices.sim.loop import VirtualClock
from devices.xbus import MID

RATE = 100
COUNTER_START = 65536 - 250  # wraps 2.5 s into the recording
SECONDS = 5.0


def _turning(t: np.ndarray) -> Motion:
    n = len(t)
    return Motion(acc=np.tile([0.0, 0.0, 9.81], (n, 1)), gyr=np.tile([0.0, 0.0, 1.0], (n, 1)))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """(session, truth per bus id, bytes the simulator wrote after the start)."""
    out = tmp_path_factory.mktemp("master")
    clock = VirtualClock()
    dev = open_device(
        "sim:box",
        clock=clock,
        sensors=2,
        motions=[StillMotion(), _turning],
        boot_mode="config",
        drift_ppm=40.0,
        offset_s=3.0,
        burst_ms=16.0,
        spike_prob=0.05,
        spike_max_ms=30.0,
        counter_start=COUNTER_START,
        seed=3,
    )
    sent = bytearray()
    try:
        applied = dev.configure(StreamConfig(rate_hz=RATE))
        assert "sample_time_fine" not in applied.outputs  # a master has none
        writer = SessionWriter(
            make_session_folder(out, "M01"),
            subject="M01",
            side="right",
            software_version="t",
            clock=clock,
        )
        writer.add_master("master-1", dev, {"upper": 1, "forearm": 2})
        link = dev.simulator.link
        write = link.write

        def tap(data):  # what the simulator really put on the wire
            n = write(data)
            sent.extend(bytes(data[:n]))
            return n

        link.write = tap
        rec = Recorder(writer, {"master-1": dev}, status_out=None, clock=clock)  # holds it
        dev.start()
        writer.start_trial("trial1")
        rec.run(SECONDS)
        writer.end_trial()
        clock.run_for(0.1)
        rec.poll()
        rec.close()
        truth = {b: dev.simulator.truth(b) for b in (1, 2)}
        writer.finish(clean=True, reason="finished")
    finally:
        dev.close()
    return load_session(writer.folder), truth, bytes(sent)


def test_master_protocol_lists_its_sensors_and_refuses_mtdata2():
    clock = VirtualClock()
    dev = open_device("sim:m2", sensors=3, boot_mode="config", clock=clock)
    try:
        assert dev.identity.product_code == "XM-B-XB3"
        assert [s.bus_id for s in dev.sensors] == [1, 2, 3]
        assert len({s.device_id for s in dev.sensors}) == 3
        with pytest.raises(DeviceError, match="refused message 0xC0"):
            dev.request(MID.SetOutputConfiguration, b"\x10\x20\x00\x64")
        with pytest.raises(DeviceError, match="115200/period"):
            dev.configure(StreamConfig(rate_hz=99))
        # the frame counter counts sample periods: time in configuration mode between two
        # measurements shows as missing counters, never as a jump of time the counter hides
        dev.configure(StreamConfig(rate_hz=RATE))
        clock.hold()
        for _ in range(2):
            dev.start()
            clock.run_for(0.3)
            dev.stop()
            clock.run_for(0.2)
        t = dev.simulator.truth(3)
        steps = np.diff(t["counter"])
        assert np.array_equal(steps, np.rint(np.diff(t["device_s"]) * RATE))
        assert steps.max() > 10  # the pause
    finally:
        dev.close()


def test_both_segments_from_one_raw_log(recorded):
    session, truth, _ = recorded
    assert set(session.devices) == {"upper", "forearm"}
    files = sorted(p.name for p in session.path.iterdir() if p.suffix in (".mtb", ".times"))
    assert files == ["master-1.mtb", "master-1.times"]
    up, fa = session.devices["upper"], session.devices["forearm"]
    assert (up.bus_id, fa.bus_id) == (1, 2)
    assert up.master == fa.master == "master-1"
    assert up.device_id != fa.device_id
    assert up.meta["master"]["sensors"] == {"1": up.device_id, "2": fa.device_id}
    assert not session.warnings
    # every sensor's frames, and each its own motion
    n = len(up.samples)
    assert n == len(fa.samples) > 0.9 * SECONDS * RATE
    assert np.array_equal(up.samples.packet_counter, fa.samples.packet_counter)
    assert np.allclose(up.samples.gyr, 0.0) and np.allclose(fa.samples.gyr, [0.0, 0.0, 1.0])
    for seg, bid in (("upper", 1), ("forearm", 2)):
        t = truth[bid]
        smp = session.devices[seg].samples
        i = np.searchsorted(t["counter"], smp.packet_counter)
        assert np.array_equal(t["counter"][i], smp.packet_counter)
        assert np.allclose(smp.acc, t["acc"][i], atol=1e-5)


def test_raw_bytes_stored_once_as_received(recorded):
    session, _, sent = recorded
    up = session.devices["upper"]
    raw = (session.path / "master-1.mtb").read_bytes()
    body = raw[up.meta["header_bytes"] :]
    assert raw[:3] == bytes((0xFA, 0xFF, MID.Configuration))  # the master's Configuration
    assert up.meta["bytes"] == len(raw) and up.reads["nbytes"].sum() == len(body)
    assert hashlib.sha256(body).hexdigest() == hashlib.sha256(sent[: len(body)]).hexdigest()
    assert len(sent) - len(body) < 4000  # only what came after the last read (stop, ack)


def test_counter_wraps_and_sensors_are_aligned_exactly(recorded):
    session, truth, _ = recorded
    raw = session.devices["upper"].samples.packet_counter_raw
    assert raw.max() > 65000 and raw.min() < 500  # the 16-bit counter wrapped
    syncs, errors = session_device_syncs(session)
    assert errors == {}
    up, fa = syncs["upper"], syncs["forearm"]
    assert up.method == fa.method == "shared-counter"
    assert np.array_equal(up.counter, fa.counter)
    assert np.all(np.diff(up.counter[up.order]) == 1)  # unwrapped across the wrap, no gap
    assert np.array_equal(up.host_time_s, fa.host_time_s)  # same counter, same host time
    # against the simulator's truth: the true host time of each sample
    t0 = session.meta["t0_mono_ns"]
    pc = session.devices["upper"].samples.packet_counter
    idx = np.flatnonzero(np.isfinite(session.devices["upper"].receive_s))
    true_s = (truth[1]["t_host_ns"][np.searchsorted(truth[1]["counter"], pc[idx])] - t0) / 1e9
    err = up.host_time_s - true_s
    late = err[true_s > true_s[0] + 1.0]
    assert np.sqrt(np.mean((late - np.median(late)) ** 2)) < 0.5e-3  # RMS about the median
    assert np.abs(late).max() < 3e-3  # worst case (the pty's latency floor included)
    steps = np.diff(up.host_time_s[up.order])
    # the master's clock: one straight line through the shared counter (every step equal), its
    # rate fitted from 5 s of receive times with 16 ms bursts and 30 ms spikes, which pins it to
    # a few 1e-4 (3e-4 seen under load); the time error itself is checked against the truth above
    assert np.ptp(steps) < 1e-9
    assert np.allclose(steps, 1.0 / RATE / (1 + 40e-6), rtol=1e-3)
    report = compute_session_sync(session)["devices"]
    for seg, bid in (("upper", 1), ("forearm", 2)):
        assert report[seg]["method"] == "shared-counter" and report[seg]["bus_id"] == bid
        assert report[seg]["alignment_uncertainty_ms"] == 0.0 and report[seg]["gaps"] == 0


def test_cli_records_a_simulated_master_through_a_disconnect(tmp_path, cli, virtual_sims):
    """In-process on the virtual clock (``virtual_sims``): the unplugged port, the reconnect
    retries every 0.5 s and the handshake again all happen in virtual time, so the master is
    back within the 2 s however loaded the machine (over a pty in real time the reconnect's
    handshake could miss the end of the recording, or fail)."""
    r = cli(
        "record", "--sim", "--sim-master", "--duration", "2", "--out", tmp_path,
        "--sim-motion", "still", "--sim-fault", "upper:disconnect@0.8:0.3",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    folder = r.stdout.strip().splitlines()[-1]
    meta = json.loads((tmp_path / folder / "session.json").read_text())
    assert [(d["segment"], d["bus_id"], d["files"]["mtb"]) for d in meta["devices"]] == [
        ("upper", 1, "master-1.mtb"),
        ("forearm", 2, "master-1.mtb"),
    ]
    r = cli("inspect", "--json", folder)
    assert r.returncode == 0, r.stderr
    devs = {d["segment"]: d for d in json.loads(r.stdout)["devices"]}
    assert devs["upper"]["sync"]["method"] == devs["forearm"]["sync"]["method"] == "shared-counter"
    assert devs["forearm"]["bus_id"] == 2 and devs["forearm"]["frames"] > 120
    # the master unplugged and came back: an event on each of its segments, the time it was
    # away shows as missing counters on both
    for d in devs.values():
        assert [e["type"] for e in d["events"]] == ["disconnect", "reconnect"]
        assert d["missing_frames"] == devs["upper"]["missing_frames"] >= 20
        assert d["sync"]["gaps"] == 1
    text = cli("inspect", folder).stdout
    assert "bus id 1 of master" in text and "method shared-counter" in text


@pytest.mark.parametrize(
    ("ports", "message"),
    [
        (("sim:box#1", "sim:box#3"), r"--forearm sim:box#3: the master at sim:box has no sensor"),
        (("sim:box#2", "sim:box#2"), r"--upper and --forearm both give bus id 2 of sim:box"),
        (("sim:box#1", "sim:box"), r"once as a master \(PORT#N\) and once as a device"),
        (("sim:box#0", "sim:box#1"), r"--upper 'sim:box#0': give a sensor behind a master"),
    ],
)
def test_bad_mapping_is_one_line(tmp_path, capsys, ports, message):
    # --side: required without --sim (issue 16)
    code = main(
        ["record", "--upper", ports[0], "--forearm", ports[1], "--subject", "S01",
         "--side", "right", "--duration", "1", "--out", str(tmp_path)]
    )  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("armtrack: error: ")
    assert re.search(message, err), err
    assert list(tmp_path.iterdir()) == []  # no session folder


def test_master_session_processes(recorded, tmp_path):
    """Processing reads the two segments of the master like two devices (same grid)."""
    session, _, _ = recorded
    sensors = {s: SensorCalibration(s, np.eye(3), {"axis_spread_deg": 0.5}) for s in SEGMENTS}
    cal = save_calibration(Calibration(side="right", sensors=sensors), tmp_path / "cal.json")
    ps = process_session(session.path, ProcessOptions(calibration=cal))
    (trial,) = ps.trials
    assert trial.name == "trial1" and trial.time_s.size > 3 * RATE
    assert {d["method"] for d in ps.sync.values()} == {"shared-counter"}
    assert all(d["alignment_uncertainty_ms"] == 0.0 for d in ps.sync.values())
    for q in trial.free.quats.values():
        assert np.isfinite(q).all(axis=1).mean() > 0.9
    sig = {d.segment: d for d in trial.signals}
    assert set(sig) == {"upper_arm", "forearm"}  # the results' segment names
    assert np.array_equal(sig["upper_arm"].time_s, sig["forearm"].time_s)  # sampled together
    assert np.allclose(sig["forearm"].gyr, [0.0, 0.0, 1.0], atol=1e-6)
    assert np.allclose(sig["upper_arm"].gyr, 0.0, atol=1e-6)
