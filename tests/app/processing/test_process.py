"""armtrack process on a short simulated session recorded through the real recorder over ptys.

The session (the three calibration movements and 20 s of the eating routine) is recorded once
per module, six times faster than real time (as ``armtrack demo`` does), and copied for the
tests that damage it.
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.calibration.file import Calibration, SensorCalibration, save_calibration
from app.calibration.session import rotation_error_deg
from app.cli import main
from app.errors import UserError
from app.processing.pipeline import ProcessOptions, process_session, run_process
from app.processing.results import heading_correction_deg, read_results, results_dir
from app.progress import Progress
from app.session.sync import compute_session_sync
from app.sim.demo import check_against_truth
from app.sim.session import CALIBRATION_PLAN, TrialPlan, record_sim_session

PLAN = (*CALIBRATION_PLAN, TrialPlan("eating", "eating", max_s=20.0))


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("sessions")
    return record_sim_session(root, plan=PLAN, seed=3, time_scale=6.0)


@pytest.fixture(scope="module")
def synthesised(tmp_path_factory):
    """The same plan written through the recorder's writer without devices (no pty, no
    waiting): for the tests of processing's behaviour rather than of a real recording."""
    from app.sim.session import synthesise_sim_session

    root = tmp_path_factory.mktemp("synthesised")
    return synthesise_sim_session(root, plan=PLAN, seed=3, drift_ppm=(-40.0, 35.0))


@pytest.fixture
def session_copy(synthesised, tmp_path):
    """The synthesised session, copied, without processed results."""
    dst = tmp_path / synthesised.folder.name
    shutil.copytree(synthesised.folder, dst, ignore=shutil.ignore_patterns("processed"))
    return dst


def _digests(folder: Path) -> dict[str, str]:
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _edit_session(folder: Path, edit) -> None:
    path = folder / "session.json"
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))


def _assert_nothing_written(folder: Path) -> None:
    assert not results_dir(folder).exists()
    assert not [p.name for p in folder.iterdir() if p.name.startswith(".processed")]


@pytest.mark.realtime  # the session recorded over ptys
def test_process_recovers_calibration_and_arm(recording):
    opts = ProcessOptions(method="joint", offline=True)
    ps, out = run_process(recording.folder, opts)
    back = read_results(recording.folder)
    assert out == results_dir(recording.folder)
    assert [t.name for t in back.trials] == [p.name for p in PLAN]
    assert [t.kind for t in back.trials] == ["calibration"] * 3 + ["task"]
    # calibration from the session's calibration trials, against the simulator's true R_SF
    for seg, res_seg in (("upper", "upper_arm"), ("forearm", "forearm")):
        err = rotation_error_deg(back.calibrations[res_seg].R_SF, recording.true_rotation[seg])
        assert err < 2.0, (seg, err)
        assert back.calibrations[res_seg].quality
    eating = back.trials[-1]
    assert eating.has_estimates
    dt = np.diff(eating.time_s)
    assert np.allclose(dt, 0.01)
    assert eating.start_s <= eating.time_s[0] < eating.time_s[-1] <= eating.end_s
    # estimated over the whole trial: one stretch without gaps, and at most 0.2 s missing at its
    # ends (the trial's start and end are host times; the recording runs 6x faster than real
    # time, so a first or last frame read 30 ms late on a loaded machine is 0.2 s of the trial)
    assert eating.figures["gap_free_stretches"] == 1.0
    missing_s = (1.0 - eating.figures["estimated_fraction"]) * (eating.end_s - eating.start_s)
    assert missing_s <= 0.2, missing_s
    for est in (eating.free, eating.constrained):
        for q in est.quats.values():
            assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    # offline, the constraint holds from the first sample: the free estimate starts there too
    for seg in ("upper_arm", "forearm"):
        h = np.radians(
            heading_correction_deg(eating.constrained.quats[seg], eating.free.quats[seg])
        )
        start = np.degrees(np.arctan2(np.sin(h[:200]).mean(), np.cos(h[:200]).mean()))
        assert abs(start) < 0.5, (seg, start)
        assert np.ptp(np.unwrap(h)) > 0  # and then drifts away
    # both devices on one clock: the sync report sees the simulated drifts (-40, +35 ppm); the
    # recording is short (15 s of host time) and the machine may be busy: a loose bound
    drifts = sorted(s["drift_ppm"] for s in back.sync.values())
    assert abs(drifts[0] + 40) < 30 and abs(drifts[1] - 35) < 30, drifts
    for s in back.sync.values():
        # in simulated ms: ×6 session, so 10 ms of host scheduling latency reads as 60 ms
        assert s["alignment_uncertainty_ms"] < 10.0 * 6.0, s
    # against the simulator's truth: the constraint brings the relative orientation close
    check = check_against_truth(ps, recording)
    (task,) = check.tasks
    assert task.samples > 1500
    # measured 8.8-9.1°: a 20 s trial of core.armsim's idealised arm (carrying angle exactly
    # c0 + c1·flexion), on which "joint"'s random carrying part costs accuracy (4-5° offline
    # on the plain simulator, docs/methods/filter-and-constraint.md); no constraint: 26°
    assert task.error_constrained_deg < 10.0, task
    assert task.error_constrained_deg < 0.5 * task.error_free_deg, task
    assert abs(task.adduction_constrained_deg - task.adduction_true_deg) < 7.0, task
    report = (out / "report.txt").read_text()
    for text in ("Calibration", "axis_spread_deg", "drift_ppm", "adduction RMS", "method: joint"):
        assert text in report
    # offline the constraint holds from the first estimated sample
    assert eating.figures["constraint_from_s"] == pytest.approx(eating.time_s[0] - eating.start_s)
    # and wherever there is an estimate (both fractions are of the whole trial, whose ends may
    # lack a few samples on a loaded machine; see above)
    assert eating.figures["constrained_fraction"] == eating.figures["estimated_fraction"]
    assert "constraint_from_s" in report


@pytest.mark.realtime  # the session recorded over ptys
def test_scaled_session_times_agree_in_inspect_sync_and_process(recording):
    """A session recorded ×6 faster than real time: load_session gives every time in simulated
    (session) seconds, so inspect counts each trial's frames as the simulator played them, the
    device durations span the session, and process sees the same frames."""
    from app.commands.inspect import summary
    from app.session.reader import load_session
    from app.sim.session import LEAD_S, TAIL_S

    session = load_session(recording.folder)
    assert session.time_scale == 6.0
    s = summary(session)
    span = max(t["end_s"] for t in s["trials"]) - min(t["start_s"] for t in s["trials"])
    for d in s["devices"]:
        # the recorder runs 0.3 host s (1.8 s simulated) before the first trial
        assert span < d["duration_s"] < span + 4.0, (d["duration_s"], span)
        assert d["sync"]["jitter_ms"] > 0
    ps = process_session(recording.folder, ProcessOptions())
    by_name = {t.name: t for t in ps.trials}
    for t in s["trials"]:
        truth = recording.trials[t["name"]]
        played = truth.trial.time.size  # the samples of the movement, all inside the trial
        # the still lead and tail, and the recorder's host-time steps at start and end (×6)
        slack = round((LEAD_S + TAIL_S) * 100 + 0.25 * 6 * 100)
        for seg, n in t["frames"].items():
            assert played <= n <= played + slack, (t["name"], seg, n, played)
        # the truth's first sample lies inside the trial on the same clock
        assert t["start_s"] < truth.t0_s < truth.t0_s + truth.trial.time[-1] < t["end_s"]
        for sig in by_name[t["name"]].signals:
            seg = "upper" if sig.segment == "upper_arm" else "forearm"
            # the common grid (sample times, where both devices have data) and the frames
            # received within the trial differ by the other device's later start or earlier
            # end and by the receive latency at the trial's edges: a few frames, but on a
            # loaded host up to the recorder's host-time steps ×6 (16 frames seen)
            extra = sig.time_s.size - t["frames"][seg]
            assert abs(extra) <= 10 + round(0.25 * 6 * 100), (t["name"], seg, extra)
    sync = compute_session_sync(session)
    assert sync["time_scale"] == 6.0
    for seg, entry in sync["devices"].items():
        # the device clock against the simulated host clock: the simulator's -40 / +35 ppm
        assert abs(entry["drift_ppm"] - {"upper": -40.0, "forearm": 35.0}[seg]) < 30, entry


@pytest.mark.realtime  # the session recorded over ptys
def test_calibration_steps_are_found_and_shown_in_the_review(recording, tmp_path):
    """Process fills each calibration trial's steps (still phases and every repetition, as
    the simulator played them) and the review logs their boundaries as annotations."""
    from rerun.chunk import RrdReader

    from app.review.write import recording_id, write_review
    from core.sim.scenarios import REPETITIONS

    ps = process_session(recording.folder, ProcessOptions())
    movement = {"calib_forearm": "pronation", "calib_upper_rotation": "rotation"}
    movement["calib_upper_abduction"] = "abduction"
    for t in ps.trials:
        if t.kind == "task":
            assert t.steps == []
            continue
        names = [s.name for s in t.steps]
        reps = [f"{movement[t.name]} {k}" for k in range(1, REPETITIONS + 1)]
        assert [n for n in names if n != "still"] == reps, names
        assert names[0] == names[-1] == "still"  # starts and ends still
        truth = recording.trials[t.name]
        moving = t.steps[1].start_s, t.steps[-2].end_s
        assert truth.t0_s - 0.1 < moving[0] and moving[1] < truth.time_s[-1] + 0.1
        for a, b in zip(t.steps, t.steps[1:], strict=False):
            assert t.start_s - 0.05 <= a.start_s < a.end_s <= b.start_s <= t.end_s + 0.05
    out = tmp_path / "review.rrd"
    write_review(recording.folder, ps, out=out)
    reader = RrdReader(out)
    store = next(
        s for s in reader.recordings() if s.recording_id == recording_id(ps.info, "calib_forearm")
    )
    texts = []
    for chunk in reader.stream(store=store).to_chunks():
        if chunk.entity_path == "/events" and not chunk.is_static:
            texts += [x[0] for x in chunk.to_record_batch().column("TextLog:text").to_pylist()]
    for k in range(1, REPETITIONS + 1):
        assert f"step pronation {k} starts" in texts and f"step pronation {k} ends" in texts
    assert texts.count("step still starts") == 2


def test_trial_left_open_by_a_crash_is_closed_at_the_last_sample(session_copy):
    """A recorder killed during the last trial leaves its ``end_s`` null and the session not
    complete: process closes the trial at the last sample received and says so in the report."""
    meta = json.loads((session_copy / "session.json").read_text())
    end_before = meta["trials"][-1]["end_s"]

    def crash(m):
        m["trials"][-1]["end_s"] = None
        m.update(complete=False, end_reason=None, ended_utc=None)

    _edit_session(session_copy, crash)
    raw_before = _digests(session_copy)
    ps, _ = run_process(session_copy, ProcessOptions())
    eating = ps.trials[-1]
    assert eating.name == "eating" and eating.kind == "task" and eating.has_estimates
    last = max(float(s.time_s[-1]) for s in eating.signals)
    assert eating.end_s == pytest.approx(last)
    assert end_before - 0.5 < eating.end_s < end_before + 3.0  # the recorder ran on briefly
    assert eating.time_s.size > 1500 and eating.figures["estimated_fraction"] > 0.95
    report = (results_dir(session_copy) / "report.txt").read_text()
    assert "the recording did not end cleanly" in report
    assert "trial 'eating' was never ended" in report and "closed at the last sample" in report
    after = {k: v for k, v in _digests(session_copy).items() if not k.startswith("processed/")}
    assert after == raw_before  # session.json is not rewritten


def test_processing_twice_is_identical_and_raw_files_untouched(session_copy):
    shutil.rmtree(results_dir(session_copy), ignore_errors=True)
    raw_before = _digests(session_copy)
    run_process(session_copy, ProcessOptions())
    first = _digests(results_dir(session_copy))
    run_process(session_copy, ProcessOptions())
    second = _digests(results_dir(session_copy))
    assert first == second
    assert {"manifest.json", "report.txt", "04_eating.csv", "04_eating.npz"} <= set(first)
    raw_after = {k: v for k, v in _digests(session_copy).items() if not k.startswith("processed/")}
    assert raw_after == raw_before


def test_no_calibration_trials(session_copy):
    _edit_session(
        session_copy,
        lambda m: m.update(trials=[t for t in m["trials"] if not t["name"].startswith("calib")]),
    )
    with pytest.raises(UserError, match=r"no calibration trials.*--calibration"):
        process_session(session_copy)
    _assert_nothing_written(session_copy)


def test_missing_device_file(session_copy):
    (session_copy / "forearm.mtb").unlink()
    with pytest.raises(UserError, match=r"forearm\.mtb"):
        run_process(session_copy)
    _assert_nothing_written(session_copy)


def test_unusable_calibration_names_the_quality_figure(session_copy):
    def still_only(meta):  # the forearm trial cut to its first still second: no movement
        t = next(t for t in meta["trials"] if t["name"] == "calib_forearm")
        t["end_s"] = t["start_s"] + 1.5

    _edit_session(session_copy, still_only)
    with pytest.raises(UserError, match=r"calib_forearm.*quality figure \w+"):
        run_process(session_copy)
    _assert_nothing_written(session_copy)


def test_failed_processing_keeps_earlier_results(session_copy):
    run_process(session_copy)
    before = _digests(results_dir(session_copy))
    (session_copy / "upper.times").unlink()
    with pytest.raises(UserError, match=r"upper\.times"):
        run_process(session_copy)
    assert _digests(results_dir(session_copy)) == before
    assert read_results(session_copy).trials


@pytest.mark.realtime  # the session recorded over ptys
def test_calibration_file(recording, session_copy, tmp_path):
    rot = {seg: np.asarray(r) for seg, r in recording.true_rotation.items()}
    cal = Calibration(
        side="right",
        sensors={s: SensorCalibration(s, r, {"axis_spread_deg": 0.5}) for s, r in rot.items()},
    )
    path = save_calibration(cal, tmp_path / "calibration.json")
    # a session without calibration trials processes with the file
    _edit_session(
        session_copy,
        lambda m: m.update(trials=[t for t in m["trials"] if not t["name"].startswith("calib")]),
    )
    ps = process_session(session_copy, ProcessOptions(calibration=path))
    assert np.allclose(ps.calibrations["forearm"].R_SF, rot["forearm"])
    assert np.allclose(ps.calibrations["upper_arm"].R_SF, rot["upper"])
    assert "calibration file" in ps.calibrations["forearm"].source
    assert [t.name for t in ps.trials] == ["eating"]
    # a calibration of the other arm is refused
    left = save_calibration(Calibration(side="left", sensors=cal.sensors), tmp_path / "left.json")
    with pytest.raises(UserError, match="left arm"):
        process_session(session_copy, ProcessOptions(calibration=left))
    # a file without the forearm sensor
    part = save_calibration(
        Calibration(side="right", sensors={"upper": cal.sensors["upper"]}), tmp_path / "p.json"
    )
    with pytest.raises(UserError, match="forearm"):
        process_session(session_copy, ProcessOptions(calibration=part))


def test_cli(session_copy, capsys):
    assert main(["process", str(session_copy), "--quiet"]) == 0
    out = capsys.readouterr()
    assert out.out.strip() == str(results_dir(session_copy))
    assert main(["process", str(session_copy), "--adduction-std-deg", "-1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("armtrack: error: --adduction-std-deg") and err.count("\n") == 1
    assert main(["process", str(session_copy / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("armtrack: error: no session folder") and "Traceback" not in err


def test_progress_only_on_a_tty_or_when_long():
    quiet = io.StringIO()
    p = Progress(10, "job", stream=quiet)
    p.advance("a", 5)
    p.close()
    assert quiet.getvalue() == ""
    log = io.StringIO()
    p = Progress(10, "job", stream=log, long=True)
    p.advance("first", 0)
    p.advance("second", 5)
    lines = log.getvalue().splitlines()
    assert len(lines) == 2 and lines[1].startswith("job:  50%") and lines[1].endswith("second")

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty = Tty()
    p = Progress(4, "job", stream=tty, width=4)
    p.advance("x", 2)
    p.close()
    assert "\r\033[Kjob: [##..]  50% x" in tty.getvalue()


@pytest.mark.realtime  # the session recorded over ptys
def test_gap_is_not_bridged(recording, tmp_path):
    """A device unplugged for 2 s mid-trial: that stretch stays NaN, both sides are estimated."""
    cmd = [sys.executable, "-m", "app", "record", "--sim", "--duration", "8", "--out"]
    cmd += [str(tmp_path), "--sim-fault", "forearm:disconnect@3:2"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    folder = Path(proc.stdout.strip().splitlines()[-1])
    rot = {seg: np.asarray(r) for seg, r in recording.true_rotation.items()}
    cal = Calibration(side="right", sensors={s: SensorCalibration(s, r) for s, r in rot.items()})
    path = save_calibration(cal, tmp_path / "calibration.json")
    ps, _ = run_process(folder, ProcessOptions(calibration=path))
    (trial,) = ps.trials
    q = trial.free.quats["forearm"]  # the constrained one is also NaN until it takes hold
    missing = ~np.isfinite(q).all(axis=1)
    assert 1.0 < missing.sum() / 100.0 < 4.0  # about the 2 s unplugged (and the reconnect)
    assert trial.figures["gap_free_stretches"] == 2.0
    assert 0.5 < trial.figures["estimated_fraction"] < 0.9
    gap_t = trial.time_s[missing]
    assert 2.0 < gap_t.min() and gap_t.max() < 7.5  # inside the trial, not at its ends
    assert np.isnan(trial.free.angles.adduction[missing]).all()
    assert np.isfinite(trial.free.angles.flexion[~missing]).all()
    assert not np.isfinite(trial.constrained.angles.flexion[missing]).any()
    assert "heading correction" in (results_dir(folder) / "report.txt").read_text()


def test_synthesised_session(synthesised):
    """The writer-level synthesis (no devices, used by bench/bench_process.py) processes like a
    recording, and deterministically: its clocks are known exactly."""
    rec = synthesised
    ps = process_session(rec.folder, ProcessOptions(method="joint", offline=True))
    drifts = sorted(s["drift_ppm"] for s in ps.sync.values())
    assert abs(drifts[0] + 40) < 5 and abs(drifts[1] - 35) < 5, drifts  # 90 s of data
    for seg, res_seg in (("upper", "upper_arm"), ("forearm", "forearm")):
        err = rotation_error_deg(ps.calibrations[res_seg].R_SF, rec.true_rotation[seg])
        assert err < 2.0, (seg, err)
    (task,) = check_against_truth(ps, rec).tasks
    # measured 8.8-9.1° (20 s on the idealised arm, see test_process_recovers_calibration_and_arm)
    assert task.error_constrained_deg < 10.0, task
    assert task.error_constrained_deg < 0.5 * task.error_free_deg, task


@pytest.mark.parametrize("offline", [False, True])
def test_constrained_estimate_is_nan_until_the_constraint_takes_hold(offline):
    """ "joint" constrains from the first sample (its bank of relative-heading hypotheses), online
    and offline, so the constrained estimate covers the moving run; over a still stretch where the
    relative heading is never observable it is NaN. The free estimate covers everything."""
    from app.processing.pipeline import _estimate_trial
    from app.processing.results import CalibrationResult
    from core import armsim, estimate_arm

    sim = armsim.simulate("eating", 100.0, seed=1, duration_s=15.0)
    n_move = sim.n
    n_still = 300  # a second run: the arm held still, the constraint cannot take hold
    acc = {}
    gyr = {}
    for seg, imu in (("upper", sim.upper), ("forearm", sim.fore)):
        acc[seg] = np.vstack([imu.acc, np.tile(imu.acc[-1], (n_still, 1))])
        gyr[seg] = np.vstack([imu.gyr, np.zeros((n_still, 3))])
    cals = {
        "upper_arm": CalibrationResult("upper_arm", "u", sim.upper.rotation, {}, ""),
        "forearm": CalibrationResult("forearm", "f", sim.fore.rotation, {}, ""),
    }
    runs = [(0, n_move), (n_move, n_move + n_still)]
    opt = ProcessOptions(method="joint", offline=offline)

    def source(a, b):
        return acc["upper"][a:b], gyr["upper"][a:b], acc["forearm"][a:b], gyr["forearm"][a:b]

    con, free, held = _estimate_trial(source, runs, n_move + n_still, 100.0, cals, "right", opt)
    ref = estimate_arm(sim.upper.acc, sim.upper.gyr, sim.fore.acc, sim.fore.gyr, 100.0,
                       upper_rotation=sim.upper.rotation, fore_rotation=sim.fore.rotation,
                       method="joint", offline=offline)  # fmt: skip
    k = held[0]
    assert k == ref.align_index
    assert k == 0, k
    assert held[1] == -1
    ok = np.isfinite(con.quats["forearm"]).all(axis=1)
    assert not ok[:k].any() and ok[k:n_move].all() and not ok[n_move:].any()
    for a in ("adduction", "flexion", "carrying", "pronation"):
        v = getattr(con.angles, a)
        assert np.array_equal(np.isfinite(v), ok), a
        assert np.isfinite(getattr(free.angles, a)).all(), a
    assert np.isfinite(free.quats["upper_arm"]).all()
    # where it holds, the constrained relative orientation is close to the truth
    from core.kinematics import relative_orientation_error_deg

    e = relative_orientation_error_deg(
        con.quats["upper_arm"][k:n_move], con.quats["forearm"][k:n_move],
        sim.upper.segment_quat[k:], sim.fore.segment_quat[k:],
    )  # fmt: skip
    assert np.sqrt(np.mean(e**2)) < 10.0


def test_calibration_refinement_is_reported_and_can_be_turned_off(session_copy, recording):
    """By default the forearm's pronation axis comes from both sensors of its calibration
    movement and both R_SF are refined from the task trials; the report says per axis how far
    it moved and why. ``--no-refine`` keeps the calibration's R_SF."""
    ps, out = run_process(session_copy, ProcessOptions())
    p = ps.parameters
    assert p["refine_calibration"] is True
    assert p["calibration_refinement"] == "from task trials eating"
    for ax in ("flexion", "pronation", "long_axis", "forearm_twist"):
        assert "moved" in p[f"calibration_refinement_{ax}"], p
    assert "not observable" in p["calibration_refinement_long_axis"]
    assert "functional" in ps.calibrations["forearm"].source, ps.calibrations["forearm"].source
    assert ps.calibrations["forearm"].quality["functional"] == 1.0
    assert "refined_flexion_std_deg" in ps.calibrations["upper_arm"].quality
    for seg, res_seg in (("upper", "upper_arm"), ("forearm", "forearm")):
        err = rotation_error_deg(ps.calibrations[res_seg].R_SF, recording.true_rotation[seg])
        assert err < 2.0, (seg, err)
    report = (out / "report.txt").read_text()
    assert "calibration_refinement_flexion:" in report
    assert main(["process", str(session_copy), "--quiet", "--no-refine"]) == 0
    back = read_results(session_copy)
    assert back.parameters["refine_calibration"] is False
    assert not any(k.startswith("calibration_refinement") for k in back.parameters)


def test_an_eight_second_first_trial_is_constrained(tmp_path):
    """Issue 16: a first simulated trial of 8 s (the arm moves after 4 s in the initial pose)
    gets the constrained estimate over the whole trial instead of "never took hold" and NaN:
    the joint estimator's bank commits within a few seconds of movement."""
    from app.processing.results import constraint_held
    from app.sim.session import synthesise_sim_session

    plan = (*CALIBRATION_PLAN, TrialPlan("trial1", "eating", max_s=8.0))
    rec = synthesise_sim_session(tmp_path, plan=plan, seed=0)
    ps = process_session(rec.folder, ProcessOptions())
    (trial,) = [t for t in ps.trials if t.name == "trial1"]
    assert constraint_held(trial).mean() > 0.95  # finite constrained elbow angles
