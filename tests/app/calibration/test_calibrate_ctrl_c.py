"""Ctrl-C during the guided calibration is the ``q`` key: the accepted steps are kept.

In-process: ``run_guide`` on the virtual devices of test_calibration_guide.py, with SIGINT sent
to this process once the first step is accepted. End to end: ``armtrack calibrate`` and
``armtrack record --calibrate`` in a child process (the signal is the point), with SIGINT sent
to it once it says the first step was accepted, and Ctrl-C typed on the terminal of an
interactive ``armtrack calibrate``; each run takes 5-10 s. The child's simulated devices,
recorder and session writer run on the virtual clock (``ARMTRACK_SIM_CLOCK=virtual``,
``virtual_sims`` in tests/conftest.py): over ptys in real time a simulator thread starved by the
machine's load looked like an IMU gone silent (a step redone, so no "Accepted" where the test
sent Ctrl-C) or, during the handshake, like no device at all ("no answer").
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import app.calibration.run as calibration_run
from app.calibration.file import load_calibration
from app.calibration.run import run_guide
from tests.app.calibration.test_calibration_guide import QuietUI, make_run

pytestmark = pytest.mark.realtime  # Ctrl-C and SIGTERM sent to a running guide and a child

ROOT = Path(__file__).resolve().parents[3]
ACCEPTED = "Accepted: Forearm pronation/supination"


class CtrlCAfterAccept:
    """Guide listener: sends SIGINT to this process ``presses`` times when the first step is
    accepted (as a user pressing Ctrl-C right after it)."""

    def __init__(self, presses: int = 1) -> None:
        self.presses = presses
        self.sent = False

    def on_events(self, events, guide, now) -> None:
        if not self.sent and any(e.kind == "accepted" for e in events):
            self.sent = True
            for _ in range(self.presses):
                os.kill(os.getpid(), signal.SIGINT)


@pytest.fixture
def default_sigint():
    """Python's own SIGINT handler, whatever the test runner was started with (a runner
    started in the background of a shell inherits an ignored SIGINT)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def _run_guide_with_ctrl_c(presses: int):
    dev, subject, guide = make_run(reps=2)
    ui = QuietUI()
    listeners = [subject, CtrlCAfterAccept(presses)]
    result = run_guide(guide, dev, ui, auto=True, listeners=listeners, clock=dev.clock)
    return result, guide, ui


@pytest.mark.parametrize("presses", [1, 2])
def test_ctrl_c_quits_the_guide_like_q(default_sigint, presses):
    # two quick presses (a double tap) count as one
    term = signal.getsignal(signal.SIGTERM)
    result, guide, ui = _run_guide_with_ctrl_c(presses)
    assert signal.getsignal(signal.SIGTERM) == term  # restored too
    assert guide.finished and guide.quit and guide.interrupted
    assert [o.status for o in result.steps] == ["accepted", "pending", "pending"]
    assert set(result.sensors) == {"forearm"} and not result.complete
    assert result.verdict.startswith("incomplete")
    ctrl_c = [ln for ln in ui.lines if "Ctrl-C" in ln]
    assert ctrl_c == ["quit: Stopped by Ctrl-C: the steps accepted so far are kept (as with q)."]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


def test_a_late_second_ctrl_c_still_interrupts(default_sigint, monkeypatch):
    """Only if the loop hung after the first Ctrl-C: a later one raises KeyboardInterrupt."""
    monkeypatch.setattr(calibration_run, "FORCE_AFTER_S", 0.0)
    with pytest.raises(KeyboardInterrupt):
        _run_guide_with_ctrl_c(2)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_guide_outside_the_main_thread_leaves_sigint_alone(default_sigint):
    out = {}

    def run() -> None:
        dev, subject, guide = make_run(reps=1, steps=["calib_forearm"])
        out["result"] = run_guide(guide, dev, QuietUI(), auto=True, listeners=[subject],
                                  clock=dev.clock)  # fmt: skip

    t = threading.Thread(target=run)
    t.start()
    t.join(60)
    assert out["result"].steps[0].status == "accepted"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_interrupt_after_the_end_changes_nothing():
    dev, subject, guide = make_run(reps=1, steps=["calib_forearm"])
    run_guide(guide, dev, QuietUI(), auto=True, listeners=[subject], clock=dev.clock)
    assert guide.interrupt() == []
    assert not guide.interrupted and not guide.quit


class Child:
    """The CLI in a subprocess (SIGINT at its default, as in a terminal's foreground), its
    stdout and stderr collected line by line."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app", *args],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        self.lines = {"stdout": [], "stderr": []}
        self.seen = threading.Event()
        self.pattern = ""
        self.readers = [
            threading.Thread(target=self._read, args=(name,), daemon=True)
            for name in ("stdout", "stderr")
        ]
        for r in self.readers:
            r.start()

    def _read(self, name: str) -> None:
        for line in getattr(self.proc, name):
            self.lines[name].append(line)
            if self.pattern and self.pattern in line:
                self.seen.set()

    def ctrl_c_after(self, pattern: str, timeout: float = 120.0, sig=signal.SIGINT) -> int:
        """``sig`` (SIGINT) once ``pattern`` appears in a line; returns the exit code."""
        self.pattern = pattern
        if any(pattern in ln for lines in self.lines.values() for ln in lines):
            self.seen.set()
        try:
            end = time.monotonic() + timeout
            while not self.seen.wait(0.1):
                assert self.proc.poll() is None, f"exited before {pattern!r}:\n{self.text()}"
                assert time.monotonic() < end, f"no {pattern!r} in {timeout} s:\n{self.text()}"
            self.proc.send_signal(sig)
            code = self.proc.wait(timeout=60)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        for r in self.readers:
            r.join(10)
        return code

    @property
    def stdout(self) -> str:
        return "".join(self.lines["stdout"])

    @property
    def stderr(self) -> str:
        return "".join(self.lines["stderr"])

    def text(self) -> str:
        return f"stdout:\n{self.stdout[-3000:]}\nstderr:\n{self.stderr[-3000:]}"


def _check_session(folder: Path, by: str = "Ctrl-C") -> dict:
    """The session ended cleanly, its calibration.json keeps the forearm step only."""
    cal = load_calibration(folder / "calibration.json")
    assert set(cal.sensors) == {"forearm"} and not cal.complete
    assert cal.verdict.startswith("incomplete")
    statuses = [s["status"] for s in cal.steps]
    assert statuses == ["accepted", "pending", "pending"], statuses
    assert not [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]
    session = json.loads((folder / "session.json").read_text())
    assert session["complete"] is True, session.get("end_reason")
    assert by in session["end_reason"]
    summary = session["calibration"]
    assert summary["complete"] is False
    assert summary["quit"] is True and summary["interrupted"] is True
    assert summary["interrupted_by"] == by
    assert [t["name"] for t in session["trials"]] == ["calib_forearm"]
    trial = session["trials"][0]
    assert 0 <= trial["start_s"] < trial["end_s"]
    assert (folder / "forearm.mtb").stat().st_size > 0
    return session


def _ctrl_c_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if "Ctrl-C" in ln]


def test_calibrate_ctrl_c_keeps_the_accepted_step(tmp_path, virtual_sims):
    child = Child(
        ["calibrate", "--sim", "--yes", "--json", "--reps", "1", "--sim-speed", "3",
         "--out", str(tmp_path)]
    )  # fmt: skip
    code = child.ctrl_c_after(ACCEPTED)
    assert code == 1, child.text()  # incomplete, as after q
    assert "Traceback" not in child.stderr
    assert _ctrl_c_lines(child.stderr) == [
        "   Stopped by Ctrl-C: the steps accepted so far are kept (as with q)."
    ]
    doc = json.loads(child.stdout)  # the --json object still comes, alone on stdout
    assert doc["complete"] is False
    assert [s["segment"] for s in doc["sensors"]] == ["forearm"]
    folder = Path(doc["session"])
    assert folder.parent == tmp_path
    _check_session(folder)


def test_calibrate_sigterm_keeps_the_accepted_step_too(tmp_path, virtual_sims):
    """A stop request (SIGTERM: a process manager, a closing session) during the guide quits it
    like q, as Ctrl-C does, instead of discarding the accepted steps."""
    child = Child(
        ["calibrate", "--sim", "--yes", "--json", "--reps", "1", "--sim-speed", "3",
         "--out", str(tmp_path)]
    )  # fmt: skip
    code = child.ctrl_c_after(ACCEPTED, sig=signal.SIGTERM)
    assert code == 1, child.text()
    assert "Traceback" not in child.stderr
    stopped = [ln for ln in child.stderr.splitlines() if "Stopped by" in ln]
    assert stopped == [
        "   Stopped by a stop request (SIGTERM): the steps accepted so far are kept (as with q)."
    ]
    doc = json.loads(child.stdout)
    _check_session(Path(doc["session"]), by="a stop request (SIGTERM)")


def test_record_calibrate_ctrl_c_keeps_the_step_and_records_no_trials(tmp_path, virtual_sims):
    child = Child(
        ["record", "--sim", "--calibrate", "--reps", "1", "--duration", "1", "--out", str(tmp_path)]
    )
    code = child.ctrl_c_after(ACCEPTED)
    assert code == 0, child.text()  # as record after Ctrl-C in a trial
    assert "Traceback" not in child.stderr
    # said once; the summary then names the planned trial not recorded (issue 16)
    said = [ln for ln in _ctrl_c_lines(child.stderr) if not ln.startswith("armtrack: not recorded")]
    assert len(said) == 1, child.stderr
    assert "armtrack: not recorded (stopped by Ctrl-C during the calibration): trial1" in (
        child.stderr
    )
    assert "recording the trials anyway" not in child.stderr
    folder = Path(child.stdout.strip().splitlines()[-1])
    assert folder.parent == tmp_path
    session = _check_session(folder)
    assert "sync" in session  # the end of a normal record run (time-sync report) was reached


def test_ctrl_c_key_in_a_terminal(tmp_path, virtual_sims):
    """The key itself: Ctrl-C typed on the child's controlling terminal (the guide's cbreak
    mode keeps the terminal's SIGINT), after one step accepted by hand."""
    import fcntl
    import termios

    from tests.pty_helpers import PtyProcess, session_folder

    def controlling_tty() -> None:  # the pty (stdin) becomes the new session's terminal
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        fcntl.ioctl(0, termios.TIOCSCTTY, 0)

    cmd = [sys.executable, "-m", "app", "calibrate", "--sim", "--reps", "1", "--sim-speed", "3"]
    p = PtyProcess([*cmd, "--out", str(tmp_path)], cwd=ROOT, preexec_fn=controlling_tty)
    try:
        p.expect(r"Press Enter to start, s to skip, q to quit")
        p.send("\r")
        p.expect(r"Step good")
        p.send("\r")
        p.expect(ACCEPTED)
        p.expect(r"Step 2/3")
        p.send("\x03")  # Ctrl-C (VINTR)
        p.expect(r"Stopped by Ctrl-C: the steps accepted so far are kept")
        p.expect(r"Verdict: incomplete")
        code = p.wait()
    finally:
        p.close()
    assert code == 1, p.text[-3000:]
    assert "Traceback" not in p.text
    assert len(_ctrl_c_lines(p.text)) == 1
    _check_session(session_folder(tmp_path))
