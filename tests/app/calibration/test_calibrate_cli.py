"""``armtrack calibrate`` end to end: simulated devices, the simulated subject, and the
interactive flow driven through a real pseudo-terminal (keys without Enter, as a user types).

The simulated devices, the recorder and the session writer run on the virtual clock
(``virtual_sims`` in tests/conftest.py: in-memory links, no pty): the scripted runs go through
``app.cli.main`` in-process, faster than real time and the same on a loaded machine; the
interactive flow is a child process on a real terminal (the keys are the point), its devices on
the virtual clock too. Over ptys in real time these failed by chance under load: a simulator
thread starved of the CPU for longer than the guide's 1 s of silence ("the IMU went silent",
a step redone) or than the handshake's probe ("no answer from the device").
"""

from __future__ import annotations

import itertools
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from app.calibration.file import load_calibration
from tests.pty_helpers import PtyProcess, session_folder
from tests.recording_helpers import REPO


@pytest.mark.realtime  # a child process on a pseudo-terminal, keys typed after what it printed
def test_interactive_flow_in_a_terminal(tmp_path, virtual_sims):
    p = PtyProcess(
        [sys.executable, "-m", "app", "calibrate", "--sim", "--reps", "2", "--out", str(tmp_path)],
        cwd=REPO,
    )
    try:
        p.expect(r"Guided calibration of the right arm: 3 steps")
        p.expect(r"Step 1/3: Forearm pronation/supination")
        p.expect(r"Posture: .*palm facing down")
        p.expect(r"Press Enter to start, s to skip, q to quit")
        p.send("\r")  # Enter (the terminal turns it into a newline)
        p.expect(r"hold still")
        p.expect(r"GO! turn the palm up")
        p.expect(r"repetition 1/2")
        p.expect(r"repetition 2/2")
        p.expect(r"Step good: pronation/supination per stroke [\d.]+° \(limit: at least 30°\) ✓")
        p.send("r")  # redo a good step
        p.expect(r"Redo: Forearm pronation/supination")
        p.expect(r"GO! turn the palm up")
        p.expect(r"Step good")
        p.send("\r")  # accept
        p.expect(r"Accepted: Forearm pronation/supination")
        p.expect(r"Step 2/3: Upper-arm endo/exorotation")
        p.send("s")
        p.expect(r"Skipped: Upper-arm endo/exorotation")
        p.expect(r"Step 3/3: Upper-arm abduction")
        p.send("\r")
        p.expect(r"GO! raise the upper arm sideways")
        p.send("q")
        p.expect(r"Quitting: steps done so far are kept")
        p.expect(r"Verdict: incomplete")
        code = p.wait()
    finally:
        p.close()
    assert code == 1  # incomplete calibration
    assert "Traceback" not in p.text
    folder = session_folder(tmp_path)
    cal = load_calibration(folder / "calibration.json")
    assert set(cal.sensors) == {"forearm"} and not cal.complete
    assert [s["status"] for s in cal.steps] == ["accepted", "skipped", "pending"]
    assert cal.steps[0]["attempts"] == 2
    session = json.loads((folder / "session.json").read_text())
    trials = [t for t in session["trials"] if t.get("kind") == "calibration"]
    assert [t["name"] for t in trials] == ["calib_forearm"]
    assert 0 <= trials[0]["start_s"] < trials[0]["end_s"]
    assert session["calibration"]["quit"] is True
    assert session["complete"] is True  # the recording itself ended cleanly
    assert (folder / "forearm.mtb").stat().st_size > 0


def test_scripted_json_run_recovers_the_true_rotations(tmp_path, cli, virtual_sims):
    save = tmp_path / "subject.json"
    res = cli(
        "calibrate", "--sim", "--yes", "--json", "--reps", "2", "--sim-bad", "forearm:small",
        "--out", tmp_path / "rec", "--save", save,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    doc = json.loads(res.stdout)  # stdout holds the JSON object only
    assert doc["complete"] is True
    segs = {s["segment"]: s for s in doc["sensors"]}
    assert set(segs) == {"upper", "forearm"}
    for s in segs.values():
        rot = np.array(s["R_SF"])
        assert rot.shape == (3, 3)
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-9)
        assert s["error_deg"] < 2.0, s
        assert s["quality"]["repetitions"] == 2
    steps = {s["key"]: s for s in doc["steps"]}
    assert steps["calib_forearm"]["attempts"] == 2
    (reason,) = steps["calib_forearm"]["rejected"]
    assert re.match(r"forearm calibration: (too little rotation|the sensor did not move)", reason)
    assert reason in res.stderr  # the conversation went to stderr
    assert all(s["status"] == "accepted" for s in doc["steps"])
    # the saved file and the session's file are the same calibration
    a, b = load_calibration(save), load_calibration(doc["calibration_file"])
    for seg in ("upper", "forearm"):
        np.testing.assert_allclose(a.rotation(seg), b.rotation(seg))


@pytest.mark.parametrize(
    "args,message",
    [
        (["--sim-bad", "forearm:sloppy", "--sim"], "--sim-bad 'forearm:sloppy'"),
        (["--sim-bad", "forearm:small"], "--sim-bad only works with --sim"),
        (["--upper", "/dev/nonexistent-port"], "no --forearm PORT"),
        (["--sim", "--reps", "0"], "--reps 0"),
        (["--upper", "/dev/x#1", "--forearm", "/dev/x#2"], "behind a master (PORT#N)"),
    ],
)
def test_bad_options_give_one_line(tmp_path, capsys, args, message):
    from app.cli import main

    code = main(["calibrate", "--subject", "S1", "--out", str(tmp_path), *args])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("armtrack: error: "), err
    assert message in lines[0]
    assert not list(tmp_path.iterdir())  # nothing written


def test_record_starts_with_the_calibration(tmp_path, cli, virtual_sims):
    res = cli(
        "record", "--sim", "--calibrate", "--reps", "1", "--duration", "1", "--out", tmp_path
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    folder = Path(res.stdout.strip().splitlines()[-1])
    assert folder.parent == tmp_path
    assert "Verdict: good: both sensors calibrated" in res.stderr
    session = json.loads((folder / "session.json").read_text())
    names = [t["name"] for t in session["trials"]]
    assert names == ["calib_forearm", "calib_upper_rotation", "calib_upper_abduction", "trial1"]
    ends = [(t["start_s"], t["end_s"]) for t in session["trials"]]
    assert all(a < b for a, b in ends)
    assert all(b1 <= a2 for (_, b1), (a2, _) in itertools.pairwise(ends))
    assert session["calibration"]["complete"] is True
    assert load_calibration(folder).complete


def test_sim_speed_session_is_marked_and_processes_like_the_guide(tmp_path, cli, virtual_sims):
    """``--sim-speed 5``: the session says ``time_scale`` 5, its trials hold the frames the
    devices sent during them (rate × simulated duration), and calibrating again from the
    session's trials, as ``armtrack process`` does, gives the guide's rotations."""
    from app.processing.pipeline import ProcessOptions, _calibrate_from_trials
    from app.session.reader import load_session
    from app.session.timeline import load_session_meta, load_streams

    res = cli(
        "calibrate", "--sim", "--yes", "--json", "--reps", "2", "--sim-speed", "5",
        "--out", tmp_path / "rec",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    doc = json.loads(res.stdout)
    folder = Path(doc["session"])
    session = load_session(folder)
    assert session.meta["time_scale"] == 5.0
    assert session.trials
    for t in session.trials:
        for seg, dev in session.devices.items():
            n = int(dev.between(t.start_s, t.end_s).sum())
            expected = (t.end_s - t.start_s) * 100
            assert abs(n - expected) < 0.05 * expected + 20, (t.name, seg, n, expected)
    meta = load_session_meta(folder)
    streams = load_streams(meta, ("upper", "forearm"))
    cals, _notes = _calibrate_from_trials(meta, streams, 100.0, ProcessOptions())  # + why
    guide = {s["segment"]: np.array(s["R_SF"]) for s in doc["sensors"]}
    for seg, res_seg in (("upper", "upper_arm"), ("forearm", "forearm")):
        d = cals[res_seg].R_SF.T @ guide[seg]
        angle = np.degrees(np.arccos(np.clip((np.trace(d) - 1) / 2, -1, 1)))
        assert angle < 2.0, (seg, angle)
