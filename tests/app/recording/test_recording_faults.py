"""Faults while recording: corrupted bytes, dropped frames, a stall, unplug/replug, SIGKILL of
the recorder, a full disk (file-size limit), an unwritable folder, truncated files, bad input."""

import json
import os
import resource
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from app.cli import main
from app.session.reader import load_session
from tests.recording_helpers import REPO, record_sim, run_cli

pytestmark = pytest.mark.realtime  # faults, signals and disk errors while recording over ptys

RATE = 200


def test_corruption_drops_stall_disconnect(tmp_path, capsys):
    per_device = {
        "upper": {"schedule": [(1.0, "corrupt", 5), (2.0, "stall", 0.6)]},
        "forearm": {"schedule": [(1.0, "drop", 7), (2.0, "disconnect", 1.0)]},
    }
    session, truth = record_sim(tmp_path, 5.0, RATE, per_device)
    up, fa = session.devices["upper"], session.devices["forearm"]

    # corrupted bytes: counted, exactly the 5 damaged frames lost, everything else intact
    t = truth["upper"]
    assert up.decoded.bad_bytes > 0
    got = up.samples.packet_counter
    sent = t["counter"][t["sent"]]
    lost = np.setdiff1d(sent[sent <= got[-1]], got)
    assert len(lost) == 5
    idx = np.searchsorted(t["counter"], got)
    assert np.array_equal(up.samples.acc, t["acc"][idx].astype(np.float32).astype(float))
    # the stall: a silence in the receive times, but no frame lost to it
    assert np.diff(up.receive_s).max() > 0.5

    # dropped frames: one gap of 7 missing counters (plus the unplugged second)
    st = fa.samples.counter_stats()
    steps = np.diff(fa.samples.packet_counter)
    assert 8 in steps  # 7 dropped frames
    assert steps.max() > 0.8 * RATE  # about a second lost while unplugged
    assert st.gaps == 2
    kinds = [e["type"] for e in fa.events]
    assert kinds == ["disconnect", "reconnect"]
    reconnect_t = fa.events[1]["t_s"]
    assert (fa.receive_s > reconnect_t).sum() > RATE  # recording went on after the replug
    assert up.events == []  # the other device was not disturbed
    assert np.all(np.diff(up.receive_s) >= 0)

    assert main(["inspect", str(session.path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    by = {d["segment"]: d for d in s["devices"]}
    assert by["forearm"]["gaps"] == 2 and by["forearm"]["disconnects"] == 1
    assert by["upper"]["bad_bytes"] == up.decoded.bad_bytes > 0


def _start_recorder(out, *extra, preexec_fn=None):
    cmd = [sys.executable, "-m", "app", "record", "--sim", "--out", str(out), "--rate", "1000",
           "--sim-motion", "still", *extra]  # fmt: skip

    def child_setup() -> None:
        # Ctrl-C must reach the child whatever this process was started with (a runner started in
        # the background, or after a library that ignores SIGINT, hands an ignored SIGINT down)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if preexec_fn is not None:
            preexec_fn()

    return subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=child_setup,
    )  # fmt: skip


def _wait_for(pred, timeout=30.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.1)
    return False


def test_sigkill_loses_at_most_the_last_second(tmp_path, cli):
    proc = _start_recorder(tmp_path, "--duration", "60")
    try:

        def recording_for_3s():
            for f in tmp_path.glob("*/session.json"):
                meta = json.loads(f.read_text())
                if meta["trials"] and meta["devices"]:
                    t0 = meta["trials"][0]["start_s"] + meta["t0_mono_ns"] / 1e9
                    return time.monotonic() - t0 > 3.0
            return False

        assert _wait_for(recording_for_3s), proc.stderr.read() if proc.poll() else "no session"
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    (folder,) = tmp_path.iterdir()
    session = load_session(folder)
    assert not session.complete
    assert any("did not end cleanly" in w for w in session.warnings)
    t0 = session.meta["t0_mono_ns"] / 1e9
    for dev in session.devices.values():
        rt = dev.receive_s[np.isfinite(dev.receive_s)]
        assert rt.max() >= t_kill - t0 - 1.0  # at most the last second lost
        assert len(dev.samples) > 2500
        assert np.all(np.diff(dev.samples.packet_counter) == 1)
    res = cli("inspect", folder, "--json")
    assert res.returncode == 0 and json.loads(res.stdout)["complete"] is False


def test_full_disk_stops_with_a_clear_message_and_keeps_the_data(tmp_path):
    limit = 150_000  # bytes per file: the .mtb files reach it after about 2 s at 1000 Hz

    def small_disk():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = _start_recorder(tmp_path, "--duration", "30", preexec_fn=small_disk)
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 2, err
    assert "Traceback" not in err
    line = [x for x in err.splitlines() if x.startswith("armtrack: error:")]
    assert len(line) == 1 and "recording stopped" in line[0] and "kept in" in line[0]
    (folder,) = tmp_path.iterdir()
    session = load_session(folder)
    assert not session.complete
    for dev in session.devices.values():
        assert len(dev.samples) > 500
        assert np.all(np.diff(dev.samples.packet_counter) == 1)
        assert (folder / dev.meta["files"]["mtb"]).stat().st_size <= limit


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    res = run_cli("record", "--sim", "--duration", "1", "--out", str(blocker / "x"),
                  "--sim-motion", "still")  # fmt: skip
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "cannot write the session folder" in res.stderr and "--out" in res.stderr


def test_truncated_tail_reads_with_a_warning(tmp_path, cli):
    session, _ = record_sim(tmp_path, 1.0, RATE)
    folder = session.path
    mtb, times = folder / "upper.mtb", folder / "upper.times"
    n_before = len(session.devices["upper"].samples)
    with open(mtb, "r+b") as f:
        f.truncate(mtb.stat().st_size - 30)  # half a frame and more gone
    with open(times, "r+b") as f:
        f.truncate(times.stat().st_size - 7)  # a partial record
    meta = json.loads((folder / "session.json").read_text())
    meta["complete"] = False
    (folder / "session.json").write_text(json.dumps(meta))
    s = load_session(folder)
    dev = s.devices["upper"]
    assert n_before - 2 <= len(dev.samples) < n_before
    assert any("truncated" in w for w in s.warnings)
    assert np.all(np.diff(dev.samples.packet_counter) == 1)
    assert len(s.devices["forearm"].samples) > 0.9 * RATE
    res = cli("inspect", folder)
    assert res.returncode == 0 and "warning" in res.stdout


def test_bad_input_gives_one_line(tmp_path, capsys):
    cases = [
        ("record", "--sim", "--sim-fault", "elbow:explode@1", "--duration", "1"),
        ("record", "--sim", "--rate", "0", "--duration", "1"),
        ("record", "--sim", "--sim-drift-ppm", "a,b", "--duration", "1"),
        ("record", "--subject", "S1", "--duration", "1"),
        ("record", "--upper", "/dev/does-not-exist-armtrack", "--subject", "S1", "--duration", "1"),
        ("inspect", str(tmp_path)),
        ("inspect", str(tmp_path / "missing")),
    ]
    for args in cases:
        argv = [*args, "--out", str(tmp_path)] if args[0] == "record" else list(args)
        code = main(argv)  # in-process: the same path as the console script, minus start-up
        err = capsys.readouterr().err
        assert code == 2, (args, err)
        lines = err.strip().splitlines()
        assert lines[-1].startswith("armtrack: error:") and len(lines[-1]) < 300, (args, err)
        assert "Traceback" not in err


def test_ctrl_c_stops_cleanly(tmp_path):
    proc = _start_recorder(tmp_path, "--duration", "60")
    try:
        assert _wait_for(lambda: any(p.stat().st_size > 20_000 for p in tmp_path.glob("*/*.mtb")))
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    (folder,) = tmp_path.iterdir()
    assert out.strip().endswith(folder.name)
    session = load_session(folder)
    assert session.complete and "Ctrl-C" in session.meta["end_reason"]
    assert session.trials[0].end_s is not None and not session.warnings


def test_interactive_trials_start_and_end_with_enter(tmp_path):
    res = run_cli("record", "--sim", "--out", str(tmp_path), "--sim-motion", "still",
                  "--trial", "reach", input="\n\n")  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "Press Enter to start trial 'reach'" in res.stderr
    assert "Press Enter to end trial 'reach'" in res.stderr
    (folder,) = tmp_path.iterdir()
    (trial,) = load_session(folder).trials
    assert trial.name == "reach" and trial.end_s >= trial.start_s
