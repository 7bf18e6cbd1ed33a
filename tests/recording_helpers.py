"""Helpers for the recording tests: record simulated devices in-process, run the CLI (and
``armtrack calibrate --sim`` as a script runs it)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from app.recording.recorder import Recorder
from app.recording.session_writer import SessionWriter, make_session_folder
from app.session.reader import Session, load_session
from devices.base import StreamConfig, open_device

REPO = Path(__file__).resolve().parents[1]


def _record(
    out: Path,
    open_one,
    seconds: float,
    rate_hz: int,
    per_device: dict[str, dict] | None,
    motions: dict | None,
    during,
    sync: dict[str, str] | None,
    clock,
    after_s: float,
) -> tuple[Session, dict[str, dict[str, np.ndarray]]]:
    """The recording of ``record_sim`` and ``record_loop``: ``open_one(segment, options,
    motion)`` opens one simulated device; ``clock``: the recorder's and the session writer's
    (a held ``VirtualClock`` then moves with the recorder), None for the machine's."""
    per_device = per_device or {"upper": {}, "forearm": {}}
    on_clock = {} if clock is None else {"clock": clock}
    devices = {}
    try:
        for i, (seg, opts) in enumerate(per_device.items()):
            opts = {"boot_mode": "config", "seed": i, **opts}
            devices[seg] = open_one(seg, opts, (motions or {}).get(seg))
            role = (sync or {}).get(seg, "")
            devices[seg].configure(StreamConfig(rate_hz=rate_hz, sync=role))
        folder = make_session_folder(out, "T01")
        writer = SessionWriter(
            folder, subject="T01", side="right", software_version="test", **on_clock
        )
        for seg, dev in devices.items():
            writer.add_opened_device(seg, dev)
        rec = Recorder(writer, devices, status_out=None, **on_clock)  # it holds the clock
        for dev in devices.values():
            dev.start()
        writer.start_trial("trial1")
        if during is not None:
            during(devices) if clock is None else during(devices, clock)
        rec.run(seconds)
        writer.end_trial()
        if clock is None:
            time.sleep(after_s)
        else:
            clock.run_for(after_s)
        rec.poll()
        rec.close()
        truth = {seg: dev.simulator.truth() for seg, dev in devices.items()}
        writer.finish(clean=True, reason="finished")
    finally:
        for dev in devices.values():
            dev.close()
    return load_session(writer.folder), truth


def record_sim(
    out: Path,
    seconds: float,
    rate_hz: int,
    per_device: dict[str, dict] | None = None,
    motions: dict | None = None,
    during=None,
    sync: dict[str, str] | None = None,
) -> tuple[Session, dict[str, dict[str, np.ndarray]]]:
    """Record two simulated devices over their ptys for ``seconds``; returns the session read
    back and each simulator's ground truth. ``during(devices)`` runs right after the start;
    ``sync`` gives devices a hardware-sync role ({segment: "out" | "in"}, SetSyncSettings as
    ``armtrack record --sync-out/--sync-in`` sends them; wire the cable in ``during``)."""

    def open_one(seg: str, opts: dict, motion):
        return open_device(f"sim:{seg}", **opts, **({} if motion is None else {"motion": motion}))

    return _record(out, open_one, seconds, rate_hz, per_device, motions, during, sync, None, 0.1)


def record_loop(
    out: Path,
    seconds: float,
    rate_hz: int,
    per_device: dict[str, dict] | None = None,
    *,
    tick_s: float = 0.001,
    after_s: float = 0.1,
    os_delay_ms: float = 0.0,
    **kw,
) -> tuple[Session, dict[str, dict[str, np.ndarray]]]:
    """``record_sim`` (``motions``, ``during``, ``sync`` keywords) on the virtual clock: the
    same simulators (``per_device``: their
    ``SimSettings`` fields), device code, recorder and session writer, with in-memory links
    (``devices.sim.loop``) and one ``VirtualClock`` for all of them. ``seconds`` of recording
    take as long as the computation (a few seconds), and the bytes, receive times and session
    times are the same on every run and every machine. ``during(devices, clock)`` runs right
    after the start (schedule faults with ``SimSettings.schedule`` or ``clock``); ``after_s``
    of virtual time pass between the end of the trial and the last poll; ``os_delay_ms``: the
    host sees each delivery that much later (exponential mean: its scheduling)."""
    from devices.plugins.sim import sim_device_id
    from devices.sim import SimSettings
    from devices.sim.loop import VirtualClock, open_loop_device

    clock = VirtualClock(tick_s=tick_s)

    def open_one(seg: str, opts: dict, motion):
        settings = SimSettings(**{"device_id": sim_device_id(seg), **opts})
        return open_loop_device(seg, settings, motion, clock=clock, os_delay_ms=os_delay_ms)

    extra = [kw.pop(k, None) for k in ("motions", "during", "sync")]
    if kw:
        raise TypeError(f"record_loop: unknown options {sorted(kw)}")
    return _record(out, open_one, seconds, rate_hz, per_device, *extra, clock, after_s)


def run_cli(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "app", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
        **kw,
    )


def calibrate_sim(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """``armtrack calibrate --sim --yes ARGS...`` in a subprocess (simulated devices on ptys, the
    simulated subject), stdin closed as in a script."""
    return run_cli("calibrate", "--sim", "--yes", *args, timeout=timeout, stdin=subprocess.DEVNULL)


def simulate_session(out: Path, hours: float, seed: int, task: str = "adl") -> Path:
    """``armtrack simulate --task TASK --hours H --seed S`` into ``out`` (in-process, as a user
    runs it); returns the session folder."""
    from app.cli import main

    argv = ["simulate", "--task", task, "--hours", str(hours), "--out", str(out), "--quiet",
            "--seed", str(seed)]  # fmt: skip
    assert main(argv) == 0
    return next(p for p in Path(out).iterdir() if (p / "session.json").is_file())
