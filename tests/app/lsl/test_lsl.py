"""Lab Streaming Layer beside a recording, on loopback inside this test process: outlets stamped
through the clock model, markers, a stalled inlet and an outlet restart that cost the raw log
nothing, foreign streams recorded into the session (app.lsl)."""

from __future__ import annotations

import threading
import time
import uuid

import numpy as np
import pytest

try:  # the test extra installs pylsl, whose wheel ships liblsl; elsewhere say why, never silently
    import pylsl
except (ImportError, RuntimeError, OSError) as exc:  # RuntimeError: liblsl not loadable
    pytest.skip(
        f"pylsl (the lsl extra) is not usable here: {exc}; pip install -e '.[lsl]'",
        allow_module_level=True,
    )
from pylsl.util import LostError

from app.lsl.inlets import LslInletRecorder
from app.lsl.outlets import IMU_CHANNELS, LslPublisher, imu_source_id
from app.lsl.streams import read_lsl_streams
from app.recording.recorder import Recorder
from app.recording.session_writer import SessionWriter
from app.session.reader import load_session
from devices.base import StreamConfig, open_device


def _inlet(prop: str, value: str) -> pylsl.StreamInlet:
    found = pylsl.resolve_byprop(prop, value, 1, 5.0)
    assert found, f"no LSL stream with {prop} {value}"
    inlet = pylsl.StreamInlet(found[0], max_buflen=60, recover=True)
    inlet.open_stream(timeout=5.0)
    return inlet


def _pull_all(inlet, timeout=0.5):
    """Everything queued in ``inlet`` (its outlet may be gone: liblsl then says LostError)."""
    vals, ts = [], []
    while True:
        try:
            v, t = inlet.pull_chunk(timeout=timeout, max_samples=10000)
        except LostError:
            t = []
        if not t:
            return np.asarray(vals, float).reshape(-1, inlet.channel_count), np.asarray(ts)
        vals += v
        ts += t


def _record_pulling(argv: list[str], queries: dict[str, str], *, within_s: float = 15.0):
    """``armtrack`` ``argv`` run in-process (``app.cli.main``, in a thread, as users drive it);
    meanwhile an inlet on each LSL stream found by the predicates ``queries`` (key ->
    predicate) pulls until the run has ended and its outlets are gone. Returns (exit code,
    {key: (StreamInfo, values list, stamps array)})."""
    from app.cli import main

    result: list[int] = []
    run = threading.Thread(target=lambda: result.append(main(argv)))
    run.start()
    got: dict[str, tuple] = {}
    try:
        inlets = {}
        for key, pred in queries.items():
            found = pylsl.resolve_bypred(pred, 1, within_s)
            assert found, f"no LSL stream {pred} (armtrack returned {result or 'nothing yet'})"
            inlets[key] = pylsl.StreamInlet(found[0], max_buflen=120, recover=False)
            inlets[key].open_stream(timeout=5.0)
            got[key] = (inlets[key].info(timeout=5.0), [], [])
        t_end = time.monotonic() + 180
        while time.monotonic() < t_end:  # pulled while it records, until the outlets go
            alive = run.is_alive()
            for key, inlet in inlets.items():
                try:
                    v, t = inlet.pull_chunk(timeout=0.05, max_samples=10000)
                except LostError:
                    continue
                got[key][1].extend(v)
                got[key][2].extend(t)
            if not alive:
                break
    finally:
        run.join(60)
    return (result[0] if result else None), {
        k: (info, vals, np.asarray(ts)) for k, (info, vals, ts) in got.items()
    }


def _the_session(root):
    (folder,) = [p for p in root.iterdir() if p.is_dir()]
    return folder


@pytest.fixture(params=["hid", "master"])
def session(request, tmp_path):
    """A session being written with one device read under ``key``: a simulated HID hub as the
    upper arm, or a simulated Xbus Master with the upper arm on bus id 1 and the forearm on 2;
    its publisher has one stream per segment (a master's sensors share its clock model)."""
    subject = f"T{uuid.uuid4().hex[:8]}"
    (tmp_path / "s").mkdir()
    writer = SessionWriter(tmp_path / "s", subject=subject, side="right", software_version="t")
    if request.param == "hid":
        key, dev = "upper", open_device(f"hid-sim:{subject}", drift_ppm=300.0, offset_s=7.0)
        dev.configure(StreamConfig(rate_hz=100))
        writer.add_opened_device(key, dev)
        masters = None
    else:
        key = "master-1"
        dev = open_device(f"sim:master-{subject}", master=True, drift_ppm=300.0, offset_s=7.0)
        dev.configure(StreamConfig(rate_hz=100))
        masters = {key: {"upper": 1, "forearm": 2}}
        writer.add_master(key, dev, masters[key])
    pub = LslPublisher(
        subject=subject,
        devices={d["segment"]: (d["id"], 100.0) for d in writer.meta["devices"]},
        masters=masters,
        t0_mono_ns=writer.t0_mono_ns,
    )
    writer.listeners.append(pub.marker)
    yield subject, key, dev, writer, pub
    pub.close()
    dev.close()


def _sent(dev, bus: int = 1) -> np.ndarray:
    """The (16-bit) counters of the samples the simulated master sent so far on ``bus``."""
    truth = dev.simulator.truth(bus)
    return truth["counter"][truth["sent"]] & 0xFFFF


def _all_sent(dev, folder, sent_before: int) -> None:
    """Every sample the simulated device sent is in the session's raw log (read back): the HID
    hub's fake backend exactly (one read per report); behind the master's pty, in order and
    without a gap, at least all that was sent ``sent_before`` (the frames still in the pty when
    measurement stopped may be dropped by the stop, which is not LSL's doing)."""
    s = load_session(folder)
    if dev.plugin_name == "hid-sensor":
        assert s.devices["upper"].reads.size == dev.simulator.sent
        return
    for seg, bus in (("upper", 1), ("forearm", 2)):
        logged = s.devices[seg].samples.packet_counter_raw
        assert logged.size >= sent_before
        np.testing.assert_array_equal(logged, _sent(dev, bus)[: logged.size])


def _record(writer, devices, seconds):
    rec = Recorder(writer, devices, status_out=None)
    rec.run(seconds)
    rec.close()
    return rec


def _device_time_s(smp) -> np.ndarray:
    """SampleTimeFine (HID hub: its timestamp), else the (master's) counter at 100 Hz."""
    t = np.asarray(smp.time_s, float)
    return t if np.isfinite(t).all() else np.asarray(smp.packet_counter, float) / 100.0


@pytest.mark.realtime  # streams over LSL in real time
def test_outlet_stream_info_samples_and_clock_model_stamps(session):
    subject, key, dev, writer, pub = session
    pub.start()
    inlets = {}
    for seg, st in pub.streams.items():
        assert st.source_id == imu_source_id(subject, seg, writer.device(seg)["id"])
        inlets[seg] = _inlet("source_id", st.source_id)
        info = inlets[seg].info(timeout=5.0)
        assert (info.name(), info.type(), info.channel_count()) == (f"armtrack {seg}", "IMU", 9)
        assert info.nominal_srate() == 100.0 and info.channel_format() == pylsl.cf_float32
        ch = info.desc().child("channels").child("channel")
        labels = []
        while not ch.empty():
            labels.append((ch.child_value("label"), ch.child_value("unit")))
            ch = ch.next_sibling()
        assert labels == [(name, unit) for name, unit, _ in IMU_CHANNELS]
        acq = info.desc().child("acquisition")
        assert acq.child_value("device_id") == writer.device(seg)["id"]
    dev.start()
    writer.start_trial("t1")
    rec = _record(writer, {key: pub.tee(key, dev)}, 2.0)
    writer.end_trial()
    dev.stop()
    writer.finish(clean=True, reason="finished")
    time.sleep(0.3)
    session_ = load_session(writer.folder)
    stamps = {}
    for seg, inlet in inlets.items():
        vals, ts = _pull_all(inlet)
        d = session_.devices[seg]
        smp = d.samples
        ok = np.isfinite(smp.acc).all(axis=1)
        assert rec.status[key].frames == len(smp)
        assert len(ts) == ok.sum() == pub.streams[seg].pushed  # every inertial sample, once
        np.testing.assert_allclose(vals[:, :3], smp.acc[ok], atol=1e-4)  # float32 of the same
        np.testing.assert_allclose(vals[:, 3:6], smp.gyr[ok], atol=1e-6)
        # stamps follow the device clock through the clock model (steps of 10 ms of device
        # time scaled by the fitted drift), not the bursts in which the reads arrived
        dev_t = _device_time_s(smp)[ok]
        resid = (ts - ts[0]) - (dev_t - dev_t[0])
        assert np.ptp(resid[len(resid) // 2 :]) < 0.003, np.ptp(resid)
        recv_lsl = d.receive_s[ok]
        assert np.ptp(np.diff(ts)) < np.ptp(np.diff(recv_lsl))
        # on the LSL clock: local_clock() when it was sent, less the delivery latency
        assert abs(ts[-1] - (pub.lsl_time(writer.meta["trials"][0]["end_s"]))) < 0.5
        stamps[seg] = ts
    if key.startswith("master"):  # one clock model for the master: a frame has one stamp
        np.testing.assert_array_equal(stamps["upper"], stamps["forearm"])


@pytest.mark.realtime  # streams over LSL in real time
def test_markers_for_trials(session):
    subject, key, dev, writer, pub = session
    pub.start()
    inlet = _inlet("source_id", f"armtrack/{subject}/markers")
    dev.start()
    writer.start_trial("pouring")
    _record(writer, {key: pub.tee(key, dev)}, 0.3)
    writer.end_trial()
    time.sleep(0.3)
    m, ts = inlet.pull_chunk(timeout=2.0)
    assert [x[0] for x in m] == ["trial pouring start", "trial pouring end"]
    t = writer.meta["trials"][0]
    np.testing.assert_allclose(
        ts, pub.lsl_time(np.array([t["start_s"], t["end_s"]])), atol=1e-6, rtol=0
    )


@pytest.mark.realtime  # streams over LSL in real time
def test_stalled_inlet_and_outlet_restart_cost_the_raw_log_nothing(session):
    _, key, dev, writer, pub = session
    pub.max_pending = 5  # a starved LSL worker: reads beyond 5 waiting are left out of LSL
    pub.start()
    sid = pub.streams["upper"].source_id
    stalled = [_inlet("source_id", st.source_id) for st in pub.streams.values()]  # never pulled
    live = _inlet("source_id", sid)
    slow = threading.Event()
    push = pub._push

    def slow_push(item):  # the worker stalls for a while, as behind a frozen consumer
        if slow.is_set():
            time.sleep(0.05)
        push(item)

    pub._push = slow_push
    dev.start()
    tee = {key: pub.tee(key, dev)}
    rec = Recorder(writer, tee, status_out=None)
    rec.run(0.8)
    slow.set()
    t0 = time.monotonic()
    rec.run(1.0)
    assert time.monotonic() - t0 < 1.5  # the recorder never waited for LSL
    slow.clear()
    _pull_all(live, timeout=0.2)
    restart_lsl = pylsl.local_clock()
    sent_before = _sent(dev).size if key.startswith("master") else 0  # read in the >= 0.5 s after
    pub.restart()  # the outlet goes away and comes back with the same source id
    after = np.zeros(0)
    t_end = time.monotonic() + 10.0
    while time.monotonic() < t_end and not (after > restart_lsl).any():
        rec.run(0.5)  # liblsl's inlet finds the new outlet by its source id (a few seconds)
        _, ts = live.pull_chunk(timeout=0.0, max_samples=10000)
        after = np.append(after, ts)
    dev.stop()  # the reader thread ends; what it read is still polled into the log
    rec.poll()
    rec.close()
    writer.finish(clean=True, reason="finished")
    _all_sent(dev, writer.folder, sent_before)  # every sample the device sent is in the raw log
    assert rec.status[key].gaps == 0
    assert pub.dropped_reads > 0 and pub.restarts == 1
    # the live inlet recovered after the restart: samples stamped after it arrive
    assert (after > restart_lsl).any(), "the inlet did not recover within 10 s"
    del stalled


@pytest.mark.realtime  # streams over LSL in real time
def test_lsl_in_records_a_foreign_stream_on_the_session_clock(tmp_path):
    name = f"EMG{uuid.uuid4().hex[:6]}"
    info = pylsl.StreamInfo(name, "EMG", 4, 500.0, pylsl.cf_float32, f"amp-{name}")
    chans = info.desc().append_child("channels")
    for i in range(4):
        c = chans.append_child("channel")
        c.append_child_value("label", f"emg{i}")
        c.append_child_value("unit", "uV")
    outlet = pylsl.StreamOutlet(info)
    (tmp_path / "s").mkdir()
    writer = SessionWriter(tmp_path / "s", subject="S1", side="right", software_version="t")
    rec = LslInletRecorder(writer, [name])
    sent: list[tuple[float, float]] = []  # session s just before and after each block's stamp
    stop = threading.Event()

    def emit():
        k = 0
        while not stop.is_set():
            block = np.arange(k, k + 10, dtype=np.float32)[:, None] * np.ones(4, np.float32)
            before = writer.t_s()
            now = pylsl.local_clock()
            outlet.push_chunk(block, [now] * 10)
            sent.append((before, writer.t_s()))
            k += 10
            time.sleep(0.02)

    rec.start()
    th = threading.Thread(target=emit)
    th.start()
    time.sleep(1.5)
    stop.set()
    th.join()
    time.sleep(0.5)
    rec.close()
    writer.finish(clean=True, reason="finished")
    (st,) = read_lsl_streams(writer.folder, writer.meta)
    assert st.labels == [f"emg{i}" for i in range(4)] and st.units == ["uV"] * 4
    assert st.values.shape[1] == 4 and st.values.shape[0] >= 0.9 * 10 * len(sent)
    first = int(st.values[0, 0])
    np.testing.assert_array_equal(st.values[:, 0], np.arange(first, first + len(st.values)))
    # on the session clock: each block's time stamp maps to the session time it was pushed at
    lo, hi = np.array(sent).T
    block = (st.values[:, 0].astype(int)) // 10
    assert np.all(st.time_s >= lo[block] - 1e-3) and np.all(st.time_s <= hi[block] + 1e-3)
    assert np.all(np.diff(st.time_s) >= 0)
    assert writer.meta["lsl_streams"][0]["name"] == name


def test_lsl_in_names_a_stream_that_is_not_there(tmp_path):
    from app.errors import UserError

    (tmp_path / "s").mkdir()
    writer = SessionWriter(tmp_path / "s", subject="S1", side="right", software_version="t")
    with pytest.raises(UserError, match="no LSL stream with that name or type"):
        LslInletRecorder(writer, ["NoSuchStream42"], resolve_s=0.5).start()


@pytest.mark.realtime  # streams over LSL in real time
def test_record_lsl_and_lsl_in_from_the_command_line(tmp_path, capsys):
    """``armtrack record --sim --sim-hid --lsl --lsl-in TYPE`` run in-process: the IMU streams
    and the markers reach an inlet here, the foreign stream lands in the session."""
    subject = f"C{uuid.uuid4().hex[:8]}"
    name = f"Force{uuid.uuid4().hex[:6]}"
    outlet = pylsl.StreamOutlet(pylsl.StreamInfo(name, "Force", 1, 100.0, "float32", name))
    stop = threading.Event()

    def emit():
        k = 0
        while not stop.is_set():
            outlet.push_sample([float(k)])
            k += 1
            time.sleep(0.01)

    th = threading.Thread(target=emit)
    th.start()
    argv = ["record", "--sim", "--sim-hid", "--lsl", "--lsl-in", name, "--subject", subject]
    argv += ["--duration", "4", "--out", str(tmp_path)]
    queries = {
        "imu": f"name='armtrack upper' and starts-with(source_id, 'armtrack/{subject}/')",
        "markers": f"source_id='armtrack/{subject}/markers'",
    }
    try:
        code, got = _record_pulling(argv, queries, within_s=10.0)
    finally:
        stop.set()
        th.join()
    assert code == 0
    m = [x[0] for x in got["markers"][1]]
    ts = got["imu"][2]
    assert m[-1] == "trial trial1 end"  # (the start went out before this inlet connected)
    folder = _the_session(tmp_path)
    s = load_session(folder)
    assert len(ts) > 0.5 * len(s.devices["upper"].samples)  # the inlet joined a little late
    assert np.all(np.diff(ts) > 0)
    (st,) = read_lsl_streams(folder, s.meta)
    assert st.name == name and st.values.shape[0] > 200  # 4 s at 100 Hz, from the start
    err = capsys.readouterr().err
    assert "lsl: samples sent: upper" in err and f"lsl-in: {name}" in err


def test_angles_stream_from_the_live_estimates(tmp_path):
    from app.processing.results import ElbowAngles, Estimate

    subject = f"A{uuid.uuid4().hex[:8]}"
    pub = LslPublisher(subject=subject, devices={}, t0_mono_ns=time.monotonic_ns(), angles=True)
    pub.start()
    try:
        inlet = _inlet("source_id", f"armtrack/{subject}/angles")
        info = inlet.info(timeout=5.0)
        assert (info.name(), info.type(), info.channel_count()) == ("armtrack angles", "Angles", 5)
        n = 4
        hang = [np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0]  # segment y turned onto z
        quats = {"upper_arm": np.array([hang, hang, [1.0, 0, 0, 0], [1.0, 0, 0, 0]])}
        angles = ElbowAngles(*(np.arange(n, dtype=float) + 10 * i for i in range(4)))
        t = np.array([1.0, 1.01, 1.02, 1.03])
        pub.estimates(t, Estimate(quats=quats, angles=angles), None)
        vals, ts = _pull_all(inlet, timeout=1.0)
    finally:
        pub.close()
    np.testing.assert_allclose(vals[:, :4], np.column_stack(list(angles.as_dict().values())))
    np.testing.assert_allclose(vals[:, 4], [0.0, 0.0, 90.0, 90.0], atol=1e-4)  # elevation
    np.testing.assert_allclose(ts, pub.lsl_time(t), atol=1e-9, rtol=0)


def test_review_shows_the_foreign_streams_of_a_trial(tmp_path):
    """A session with a recorded EMG stream: review.rrd holds its channels over each trial."""
    import json as _json

    from rerun.chunk import RrdReader

    from app.processing.results import write_results
    from app.processing.synthetic_results import synthetic_session
    from app.review.write import recording_id, write_review
    from tests.rrd_helpers import component_rows

    ps = synthetic_session((3.0,), rate_hz=50.0)
    folder = tmp_path / "s"
    folder.mkdir()
    write_results(folder, ps)
    trial = ps.trials[0]
    t = np.arange(trial.start_s - 1.0, trial.end_s + 1.0, 0.01)
    head = {
        "format": "armtrack-lsl/1",
        "name": "EMG amp",
        "type": "EMG",
        "channel_count": 2,
        "channel_format": "float64",
        "labels": ["biceps", "triceps"],
        "units": ["uV"] * 2,
        "lsl_minus_monotonic_s": 0.0,
    }
    rec = np.column_stack([t, np.zeros_like(t), np.sin(t), np.cos(t)]).astype("<f8")
    (folder / "lsl-EMG.lsl").write_bytes((_json.dumps(head) + "\n").encode() + rec.tobytes())
    meta = {
        "format": "armtrack-session/1",
        "t0_mono_ns": 0,
        "lsl_streams": [
            {
                "name": "EMG amp",
                "type": "EMG",
                "files": {"lsl": "lsl-EMG.lsl", "times": "lsl-EMG.times"},
            }
        ],
    }
    (folder / "session.json").write_text(_json.dumps(meta))
    reader = RrdReader(write_review(folder))
    (store,) = [
        r for r in reader.recordings() if r.recording_id == recording_id(ps.info, trial.name)
    ]
    ts, rows = component_rows(reader, store, "/lsl/EMG_amp/biceps", "Scalars:scalars")
    inside = (t >= trial.start_s) & (t <= trial.end_s)
    np.testing.assert_allclose(ts, t[inside], atol=1e-9)
    np.testing.assert_allclose(np.ravel(rows), np.sin(t[inside]))


def test_record_refuses_an_lsl_in_stream_that_is_not_there_before_anything_opens(tmp_path, capsys):
    """``armtrack record --lsl-in NAME`` with no such stream: one line, exit 2, no session
    folder (the streams are resolved before any device opens or any folder is made)."""
    from app.cli import main

    argv = ["record", "--sim", "--side", "right", "--lsl-in", f"NoSuch{uuid.uuid4().hex[:6]}"]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "no LSL stream with that name or type" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_calibration_step_markers(tmp_path):
    """The guided calibration (``LslGuideMarkers``, a guide listener) in the marker stream: what
    the guide says stamped at the guide time it said it, and each accepted step's start and end
    stamped at the times the session stores for it."""
    from types import SimpleNamespace

    from app.calibration.guide import GuideEvent
    from app.lsl.outlets import LslGuideMarkers

    subject = f"G{uuid.uuid4().hex[:8]}"
    pub = LslPublisher(subject=subject, devices={}, t0_mono_ns=time.monotonic_ns())
    pub.start()
    step = SimpleNamespace(step=SimpleNamespace(key="still"), start_time=0.25, end_time=4.0000004)
    guide = SimpleNamespace(outcomes=[step])
    try:
        inlet = _inlet("source_id", f"armtrack/{subject}/markers")
        markers = LslGuideMarkers(pub)
        markers.on_events([GuideEvent("go", "hang the arm", step="still")], guide, 1.5)
        markers.on_events([GuideEvent("rep", "one more", step="still")], guide, 2.0)  # left out
        markers.on_events([GuideEvent("accepted", "good", step="still")], guide, 4.25)
        markers.on_events(
            [GuideEvent("withdrawn", "again", data={"withdrawn": "still"})], guide, 5.0
        )
        markers.on_events([GuideEvent("finished", "done")], guide, 6.0)
        time.sleep(0.3)
        m, ts = inlet.pull_chunk(timeout=2.0)
    finally:
        pub.close()
    assert [x[0] for x in m] == [
        "calibration still go",
        "calibration still accepted",
        "calibration still start",
        "calibration still end",
        "calibration still withdrawn",
        "calibration finished",
    ]
    want = [1.5, 4.25, 0.25, 4.0, 5.0, 6.0]  # the end rounded to 1 us, as session.json has it
    np.testing.assert_allclose(ts, pub.lsl_time(np.array(want)), atol=1e-6, rtol=0)


def _lsl_time(meta: dict, session_s) -> np.ndarray:
    """Session seconds -> LSL time, from what session.json says about the publisher."""
    off = meta["lsl_outlets"]["lsl_minus_monotonic_s"]
    scale = meta.get("time_scale", 1.0)
    return np.asarray(session_s, float) / scale + meta["t0_mono_ns"] / 1e9 + off


@pytest.mark.realtime  # records a simulated Xbus Master over a pty in real time
def test_record_lsl_publishes_the_sensors_behind_a_master(tmp_path, capsys):
    """``armtrack record --sim --sim-master --lsl`` run in-process: one IMU stream per sensor
    behind the master (its own name, source id from the sensor's device id), each sample
    stamped through the master's clock model: following its shared sample counter, one stamp
    per frame for both sensors, on the session clock of the recording's own offline sync."""
    from app.session.sync import inertial_frames, session_device_syncs

    subject = f"M{uuid.uuid4().hex[:8]}"
    argv = ["record", "--sim", "--sim-master", "--lsl", "--subject", subject]
    argv += ["--duration", "5", "--out", str(tmp_path)]
    queries = {
        seg: f"name='armtrack {seg}' and starts-with(source_id, 'armtrack/{subject}/{seg}/')"
        for seg in ("upper", "forearm")
    }
    code, got = _record_pulling(argv, queries)
    assert code == 0
    s = load_session(_the_session(tmp_path))
    syncs, errors = session_device_syncs(s)
    assert not errors
    by_counter = {}
    for seg, (info, vals, ts) in got.items():
        d = s.devices[seg]
        assert d.bus_id == (1 if seg == "upper" else 2) and d.device_id != d.meta["master"]["id"]
        assert info.type() == "IMU" and info.channel_count() == 9 and info.nominal_srate() == 100
        assert info.source_id() == imu_source_id(subject, seg, d.device_id)  # the sensor's id
        idx, _ = inertial_frames(d)
        n = len(ts)
        vals = np.asarray(vals, np.float32)
        # the inlet joined a little after the start: the frames from the one it got first
        (k,) = np.flatnonzero((d.samples.acc[idx].astype(np.float32) == vals[0, :3]).all(1))
        idx = idx[k : k + n]
        assert n > 0.5 * len(d.samples) and idx.size == n
        np.testing.assert_array_equal(vals[:, :3], d.samples.acc[idx].astype(np.float32))
        np.testing.assert_array_equal(vals[:, 3:6], d.samples.gyr[idx].astype(np.float32))
        counter = d.samples.packet_counter[idx]
        resid = (ts - ts[0]) - (counter - counter[0]) / 100.0  # the master's clock, not bursts
        assert np.ptp(resid[n // 2 :]) < 0.003, np.ptp(resid)
        # the session time of each stamp is the one the session's own sync gives that frame
        # (the offline fit over the whole recording), within a few ms once the model settled
        session_s = ts - _lsl_time(s.meta, 0.0)
        err = session_s - syncs[seg].host_time_s[k : k + n]
        assert np.abs(err[n // 2 :]).max() < 0.01, np.abs(err[n // 2 :]).max()
        by_counter[seg] = dict(zip(counter.tolist(), ts.tolist(), strict=True))
    both = by_counter["upper"].keys() & by_counter["forearm"].keys()
    assert len(both) > 100
    assert all(by_counter["upper"][c] == by_counter["forearm"][c] for c in both)
    names = {st["name"] for st in s.meta["lsl_outlets"]["streams"]}
    assert names == {"armtrack upper", "armtrack forearm", "armtrack markers"}
    assert "lsl: samples sent: upper" in capsys.readouterr().err


@pytest.mark.realtime  # the simulated subject calibrates in real time (about 30 s)
def test_record_calibrate_lsl_marks_the_steps_at_the_session_times(tmp_path):
    """``armtrack record --sim --calibrate --yes --lsl`` run in-process: every calibration step
    the session stores (its calibration trial) is ``calibration STEP start`` / ``end`` in the
    marker stream at exactly the session's step times; the guide's ``go``, ``complete`` and
    ``accepted`` of the accepted attempt lie in their order around them; the trial after the
    calibration starts and ends at its session times."""
    subject = f"K{uuid.uuid4().hex[:8]}"
    argv = ["record", "--sim", "--calibrate", "--yes", "--reps", "1", "--duration", "2"]
    argv += ["--lsl", "--subject", subject, "--out", str(tmp_path)]
    code, got = _record_pulling(argv, {"markers": f"source_id='armtrack/{subject}/markers'"})
    assert code == 0
    meta = load_session(_the_session(tmp_path)).meta
    _, marks, mts = got["markers"]
    marks = [m[0] for m in marks]
    stamp = dict(zip(marks, mts, strict=False))  # the last of each text
    steps = [t for t in meta["trials"] if t.get("kind") == "calibration"]
    assert [t["name"] for t in steps] == [
        "calib_forearm",
        "calib_upper_rotation",
        "calib_upper_abduction",
    ]
    for t in steps:
        start, end = stamp[f"calibration {t['name']} start"], stamp[f"calibration {t['name']} end"]
        np.testing.assert_allclose(
            [start, end], _lsl_time(meta, [t["start_s"], t["end_s"]]), atol=1e-6, rtol=0
        )
        i_acc = marks.index(f"calibration {t['name']} accepted")
        assert marks[i_acc + 1 : i_acc + 3] == [
            f"calibration {t['name']} start",
            f"calibration {t['name']} end",
        ]
        # the guide's words of the accepted attempt, at the guide times it said them
        if f"calibration {t['name']} go" in marks[:i_acc]:  # (the first may precede the inlet)
            i_go = max(i for i, m in enumerate(marks[:i_acc]) if m.endswith(f"{t['name']} go"))
            assert start <= mts[i_go] <= end
        complete = stamp[f"calibration {t['name']} complete"]
        assert end - 1e-6 <= complete <= mts[i_acc]
    assert "calibration finished" in marks
    (trial,) = [t for t in meta["trials"] if t["name"] == "trial1"]
    assert marks[-2:] == ["trial trial1 start", "trial trial1 end"]
    np.testing.assert_allclose(
        mts[-2:], _lsl_time(meta, [trial["start_s"], trial["end_s"]]), atol=1e-6, rtol=0
    )


@pytest.mark.realtime  # records a simulated Xbus Master over a pty in real time
def test_device_events_of_a_master_are_markers_per_segment(tmp_path):
    """A master that drops out and comes back (``--sim-fault upper:disconnect@1.5:0.5``): the
    marker stream says ``device SEGMENT disconnect`` and ``reconnect`` for both of its sensors,
    stamped at the session.json event times, and both IMU streams go on after the reconnect."""
    subject = f"E{uuid.uuid4().hex[:8]}"
    argv = ["record", "--sim", "--sim-master", "--lsl", "--subject", subject, "--duration", "5"]
    argv += ["--sim-fault", "upper:disconnect@1.5:0.5", "--out", str(tmp_path)]
    queries = {"markers": f"source_id='armtrack/{subject}/markers'"}
    queries |= {
        seg: f"name='armtrack {seg}' and starts-with(source_id, 'armtrack/{subject}/{seg}/')"
        for seg in ("upper", "forearm")
    }
    code, got = _record_pulling(argv, queries)
    assert code == 0
    s = load_session(_the_session(tmp_path))
    _, marks, mts = got["markers"]
    marks = [m[0] for m in marks]
    events = sorted(
        (e["t_s"], f"device {seg} {e['type']}") for seg, d in s.devices.items() for e in d.events
    )
    dev_marks = [(t, m) for t, m in zip(mts, marks, strict=True) if m.startswith("device ")]
    assert sorted(m for _, m in dev_marks) == sorted(e for _, e in events)
    assert {e for _, e in events} == {
        f"device {seg} {kind}"
        for seg in ("upper", "forearm")
        for kind in ("disconnect", "reconnect")
    }
    for t, m in dev_marks:
        (t_s,) = [ts for ts, e in events if e == m]
        np.testing.assert_allclose(t, _lsl_time(s.meta, t_s), atol=1e-6, rtol=0)
    back = _lsl_time(s.meta, max(t for t, e in events if e.endswith("reconnect")))
    for seg in ("upper", "forearm"):
        assert (got[seg][2] > back + 0.5).any()  # samples after the reconnect, on both
    assert marks[-1] == "trial trial1 end"


@pytest.mark.realtime  # records, then replays, simulated devices in real time
def test_device_end_events_of_a_replay_are_markers(tmp_path):
    """Replayed devices whose files end (``end`` events) are markers too, stamped at their
    session times through the replay's time scale (``--replay-speed 2``)."""
    from app.cli import main

    # 6 s at 2x: the replay runs 3 s, for the inlet to find the marker stream while it runs
    assert main(["record", "--sim", "--duration", "6", "--out", str(tmp_path / "orig")]) == 0
    orig = _the_session(tmp_path / "orig")
    subject = f"R{uuid.uuid4().hex[:8]}"
    argv = ["record", "--upper", f"replay:{orig / 'upper.mtb'}", "--forearm"]
    argv += [f"replay:{orig / 'forearm.mtb'}", "--subject", subject, "--replay-speed", "2"]
    argv += ["--side", "right"]
    argv += ["--duration", "60", "--lsl", "--out", str(tmp_path / "rec")]
    code, got = _record_pulling(argv, {"markers": f"source_id='armtrack/{subject}/markers'"})
    assert code == 0
    s = load_session(_the_session(tmp_path / "rec"))
    assert s.meta["time_scale"] == 2.0
    _, marks, mts = got["markers"]
    ends = {f"device {seg} end": d.events[-1]["t_s"] for seg, d in s.devices.items()}
    assert {d.events[-1]["type"] for d in s.devices.values()} == {"end"}
    got_ends = {m[0]: t for m, t in zip(marks, mts, strict=True) if m[0] in ends}
    assert got_ends.keys() == ends.keys()
    for m, t in got_ends.items():
        np.testing.assert_allclose(t, _lsl_time(s.meta, ends[m]), atol=1e-6, rtol=0)


@pytest.mark.realtime  # records simulated devices over ptys in real time, with the live view
def test_record_view_lsl_publishes_the_live_angles(tmp_path, capsys):
    """``armtrack record --sim --view DIR --calibration FILE --lsl`` run in-process: the
    'armtrack angles' stream carries the live view's constrained angles, sample for sample
    (the view's recording holds the same estimates), stamped through the session clock."""
    from rerun.chunk import RrdReader

    from app.calibration.file import Calibration, SensorCalibration, save_calibration
    from core import armsim
    from tests.rrd_helpers import component_rows

    arm = armsim.simulate("eating", 100.0, 0, side="right", duration_s=2.0)
    sensors = {
        seg: SensorCalibration(segment=seg, rotation=imu.rotation)
        for seg, imu in (("upper", arm.upper), ("forearm", arm.fore))
    }
    cal = save_calibration(Calibration(side="right", sensors=sensors), tmp_path / "cal.json")
    subject = f"V{uuid.uuid4().hex[:8]}"
    argv = ["record", "--sim", "--side", "right", "--subject", subject, "--duration", "4"]
    argv += ["--out", str(tmp_path / "rec"), "--view", str(tmp_path / "view")]
    argv += ["--calibration", str(cal), "--lsl"]
    code, got = _record_pulling(argv, {"angles": f"source_id='armtrack/{subject}/angles'"})
    assert code == 0
    _, vals, ts = got["angles"]
    vals = np.asarray(vals, float).reshape(-1, 5)
    assert len(ts) > 100 and np.all(np.diff(ts) > 0)
    # the same estimates in the view's recording: flexion (constrained) on the same grid
    (rrd,) = sorted((tmp_path / "view").glob("*.rrd"))
    reader = RrdReader(rrd)
    (store,) = reader.recordings()
    t_view, rows = component_rows(reader, store, "/angles/flexion", "Scalars:scalars")
    flex = np.array([np.asarray(r, float) for r in rows]).reshape(-1, 2)[:, 0]
    n = len(ts)  # the inlet joined a little after the start: the last n estimates
    assert n <= len(t_view)
    np.testing.assert_allclose(vals[:, 1], flex[-n:], atol=1e-3)  # float32, NaN where unheld
    np.testing.assert_allclose(np.diff(ts), np.diff(t_view[-n:]), atol=1e-6)
    assert np.isfinite(vals[:, 1]).any()  # the constraint took hold in 4 s of eating
    assert "lsl: samples sent: upper" in capsys.readouterr().err
