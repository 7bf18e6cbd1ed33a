"""Shared pytest configuration: the test tiers.

``realtime`` marks tests that depend on the real clock: simulated devices streaming over
pseudo-terminals in real time, commands recording them, signals sent after a delay. Their
bounds hold on an idle machine and may be missed on a loaded one. The default run leaves them
out (``addopts`` in pyproject.toml); ``pytest -m realtime`` runs only them, ``pytest -m ""``
everything (docs/developer/testing.md).
"""

from __future__ import annotations

import pytest


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """A tier without tests is not a failure: ``pytest -m realtime`` on a tree that has none
    (or a file whose tests are all in the other tier) exits 0 with a line saying so, where
    pytest would exit 5 ("no tests collected") and fail CI."""
    markexpr = session.config.getoption("markexpr", "")
    keyword = session.config.getoption("keyword", "")
    if exitstatus == pytest.ExitCode.NO_TESTS_COLLECTED and markexpr and not keyword:
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None:
            reporter.write_line(f"no tests selected by -m {markexpr!r}: none in this tier")
        session.exitstatus = pytest.ExitCode.OK


@pytest.fixture
def cli(capsys):
    """Run ``armtrack ARGS...`` in-process through ``app.cli.main`` (as users drive it, without
    a subprocess's start-up): returns a ``subprocess.CompletedProcess`` with the exit code and
    what was printed. Tests where a signal or a real process is the point use a subprocess."""
    import subprocess

    from app.cli import main

    def run(*args: object) -> subprocess.CompletedProcess:
        capsys.readouterr()
        try:
            rc = main([str(a) for a in args])
        except SystemExit as exc:  # --help, argparse errors
            rc = exc.code if isinstance(exc.code, int) else 2
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess(list(args), rc, out, err)

    return run


@pytest.fixture
def virtual_sims(monkeypatch):
    """Every ``sim:`` device opened in this test (``armtrack record --sim``, ``calibrate
    --sim`` through the ``cli`` fixture) runs on one fresh virtual clock and an in-memory link
    (``devices.sim.loop``), and so do the recorder and the session writer that record it
    (``app.recording.clock.recording_clock``): the command as users drive it, with only the
    port and the passing of time virtual. Returns the environment for a subprocess that should
    do the same (``ARMTRACK_SIM_CLOCK=virtual``)."""
    import os

    from devices.plugins import sim
    from devices.sim.loop import VirtualClock

    monkeypatch.setenv(sim.CLOCK_ENV, "virtual")
    # the host reads every 4 ms (as the simulator's own thread steps with bursts): a quarter
    # of the wake-ups of the default 1 ms tick, so a calibration takes a few seconds
    monkeypatch.setattr(sim, "_shared", {"clock": VirtualClock(tick_s=0.004)})
    return dict(os.environ)
