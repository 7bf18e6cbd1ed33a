"""Issue 16, "after record": the summary, the next command, the elapsed time, the planned
trials not recorded after Ctrl-C or the end of input, `record --calibration FILE` attaching the
file, and `--help` in the order of the work. Driven as users drive them: `app.cli.main` in-process,
or the console command in a subprocess where stdin or a signal matters."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app.calibration.file import Calibration, SensorCalibration, save_calibration
from app.cli import main

REPO = Path(__file__).resolve().parents[3]
SIM = ["record", "--sim", "--sim-motion", "still", "--rate", "50"]


def _folder(out: str) -> Path:
    return Path(out.strip().splitlines()[-1])


@pytest.mark.realtime
def test_record_prints_a_summary_and_the_next_command(tmp_path, capsys):
    argv = [*SIM, "--duration", "1", "--trial", "pour", "--trial", "drink", "--out", str(tmp_path)]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    folder = _folder(out)
    assert f"armtrack: recorded 2 trial(s) into {folder}:" in err
    for name in ("pour", "drink"):
        (line,) = [x for x in err.splitlines() if x.strip().startswith(name)]
        # wall-clock start, duration, frames and gaps of both devices
        m = re.search(
            r"(\d\d:\d\d:\d\d) UTC +([\d.]+) s +upper (\d+) frames, (\d+) gaps; "
            r"forearm (\d+) frames, (\d+) gaps",
            line,
        )
        assert m, line
        assert 0.95 <= float(m[2]) <= 1.5 and 40 <= int(m[3]) <= 80 and int(m[4]) == 0
    assert re.search(r"device upper \w+: \d+ frames, 0 gaps", err)
    # the elapsed time of each trial, also when stderr is not a terminal
    assert re.search(r"trial 'pour' 0:0[01]\.\d \| upper:", err), err
    assert f"next: armtrack process {folder} --calibration FILE" in err
    assert "not recorded" not in err


def _default_sigint() -> None:
    # the child must take Ctrl-C whatever this process was started with (a test runner started
    # in the background, or after a library that ignores SIGINT, hands an ignored SIGINT down)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _popen(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "app", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
        **kw,
    )


def _read_until(p: subprocess.Popen, text: str) -> str:
    """stderr of ``p`` up to the line holding ``text`` (at most a minute)."""
    seen = ""
    t_end = time.monotonic() + 60
    while text not in seen and time.monotonic() < t_end and p.poll() is None:
        seen += p.stderr.readline()
    return seen


@pytest.mark.realtime
def test_the_end_of_input_ends_the_recording(tmp_path):
    """`record --trial x </dev/null`: nothing to start a trial with, so the recording ends
    at once and says which planned trials were not recorded."""
    p = _popen(
        *SIM, "--trial", "x", "--trial", "y", "--out", str(tmp_path), stdin=subprocess.DEVNULL
    )
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    assert "armtrack: not recorded (stopped by the end of input): x, y" in err
    meta = json.loads((_folder(out) / "session.json").read_text())
    assert meta["complete"] and meta["trials"] == []


@pytest.mark.realtime
def test_the_end_of_input_ends_a_running_trial(tmp_path):
    p = _popen(*SIM, "--trial", "x", "--trial", "y", "--out", str(tmp_path), stdin=subprocess.PIPE)
    seen = _read_until(p, "Press Enter to start trial 'x'")
    p.stdin.write("\n")  # starts x, then the input ends
    p.stdin.flush()
    time.sleep(1.5)
    out, err = p.communicate(timeout=60)  # closes stdin: the end of input
    err = seen + err
    assert p.returncode == 0, err
    assert "armtrack: end of input: trial 'x' ended" in err
    assert "armtrack: not recorded (stopped by the end of input): y" in err
    meta = json.loads((_folder(out) / "session.json").read_text())
    (x,) = meta["trials"]
    assert x["name"] == "x" and x["end_s"] - x["start_s"] > 0.5


@pytest.mark.realtime
def test_ctrl_c_lists_the_planned_trials_not_recorded(tmp_path):
    p = _popen(
        *SIM, "--duration", "5", "--trial", "a", "--trial", "b", "--trial", "c",
        "--out", str(tmp_path),
    )  # fmt: skip
    seen = _read_until(p, "trial 'a' recording")
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    err = seen + p.communicate(timeout=60)[1]
    assert p.returncode == 0, err
    assert "armtrack: not recorded (stopped by Ctrl-C): b, c" in err
    assert "recorded 1 trial(s)" in err


def _calibration_file(path: Path, subject: str, ids: dict[str, str]) -> Path:
    sensors = {
        seg: SensorCalibration(seg, np.eye(3), {"axis_spread_deg": 1.0}, device_id=ids[seg])
        for seg in ("upper", "forearm")
    }
    return save_calibration(Calibration("right", sensors, subject=subject), path)


@pytest.mark.realtime
def test_record_calibration_attaches_the_file_and_names_other_subjects_and_devices(
    tmp_path, capsys
):
    cal = _calibration_file(
        tmp_path / "s02.json", "S02", {"upper": "0000AAAA", "forearm": "0000BBBB"}
    )
    argv = [*SIM, "--subject", "S01", "--side", "right", "--duration", "1", "--out", str(tmp_path)]
    assert main([*argv, "--calibration", str(cal)]) == 0
    out, err = capsys.readouterr()
    folder = _folder(out)
    assert "made for subject S02, this session is of subject S01" in err
    assert re.search(r"made with other devices: upper 0000AAAA \(this session: \w+\)", err)
    assert (folder / "calibration.json").read_bytes() == cal.read_bytes()
    meta = json.loads((folder / "session.json").read_text())
    assert meta["attached_calibration"] == {"from": str(cal), "file": "calibration.json"}
    assert f"next: armtrack process {folder}\n" in err + "\n"


def test_record_calibration_of_the_other_arm_is_refused_before_anything(tmp_path, capsys):
    cal = _calibration_file(tmp_path / "c.json", "S01", {"upper": "A", "forearm": "B"})
    argv = [*SIM, "--side", "left", "--duration", "1", "--out", str(tmp_path / "o")]
    assert main([*argv, "--calibration", str(cal)]) == 2
    assert "is for a right arm" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_help_lists_the_commands_in_the_order_of_the_work(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    order = ["devices", "calibrate", "record", "sessions", "inspect", "process", "review", "export"]
    where = [re.search(rf"^\s+{c}\s", text, re.M) for c in order]
    assert all(where), text
    starts = [m.start() for m in where]
    assert starts == sorted(starts), text
