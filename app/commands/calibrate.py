"""``armtrack calibrate``: the guided, checked sensor-to-segment calibration.

    armtrack calibrate --upper /dev/ttyUSB0 --forearm /dev/ttyUSB1 --subject S01 --side right
    armtrack calibrate --sim --yes --json                 # scripted, on the simulator
    armtrack calibrate --sim --sim-bad forearm:small      # watch a bad step being redone

The steps of the paper are shown one by one (Enter starts or accepts, r redoes, s skips, q or
Ctrl-C quits keeping the steps done). The devices are recorded into a session folder like
``armtrack record`` (the accepted steps are its calibration trials) and the result is written as
``calibration.json`` there (and to ``--save FILE``), reusable with ``--calibration``.
Exit code 0 when both sensors were calibrated, 1 when the calibration is incomplete.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
from pathlib import Path
from typing import Any

from app import __version__
from app.calibration.guide import GuideSettings
from app.calibration.session import Resume, load_resume, run_session_calibration
from app.calibration.steps import DEFAULT_REPETITIONS, STEP_KEYS
from app.calibration.terminal_ui import TerminalUI, format_result
from app.commands._checks import (
    add_subject_side_arguments,
    check_out_folder,
    check_segments,
    check_side,
    check_subject,
    print_side_note,
)
from app.commands._replay import (
    add_replay_argument,
    replay_clock,
    replay_options,
    replay_time_scale,
)
from app.errors import UserError
from app.recording.addresses import split_bus
from app.recording.clock import recording_clock
from app.recording.recorder import Recorder, RecordingStopped
from app.recording.session_writer import SessionWriter, make_session_folder, session_write_errors
from app.recording.tap import LiveSamples
from app.segments import SEGMENTS
from app.sim.subject import BAD_KINDS, SimulatedSubject, parse_bad
from devices.base import Device, StreamConfig, close_quietly, open_device

NAME = "calibrate"
HELP = "guided sensor-to-segment calibration (checked live; saved in a session and a file)"

DEFAULT_OUT = Path("recordings")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_guide_arguments(p)
    p.add_argument("--upper", metavar="PORT", help="port (or address) of the upper-arm IMU")
    p.add_argument("--forearm", metavar="PORT", help="port (or address) of the forearm IMU")
    p.add_argument("--sim", action="store_true", help="use two simulated devices and subject")
    add_subject_side_arguments(p)
    p.add_argument("--out", type=Path, metavar="DIR", help="folder for sessions (recordings/)")
    p.add_argument("--rate", type=int, default=100, help="sample rate in Hz (default 100)")
    add_replay_argument(p)
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument(
        "--resume",
        type=Path,
        metavar="SESSION",
        help="go on with the calibration of SESSION (interrupted, or to redo a step): its "
        "accepted steps are kept, the others are done now, into a new session folder whose "
        "calibration.json holds all steps",
    )
    p.add_argument(
        "--redo",
        action="append",
        metavar="STEP",
        choices=STEP_KEYS,
        help="with --resume: do this step again although it was accepted (repeatable; "
        f"{', '.join(STEP_KEYS)})",
    )
    p.add_argument(
        "--view",
        nargs="?",
        const="spawn",
        metavar="TARGET",
        help="show the guide and the live signals in Rerun: a new viewer (default), a "
        "rerun+http://... URL of a running one, or a folder to save the recording in",
    )
    p.add_argument("--sim-seed", type=int, default=0, help="seed of the simulated subject")
    p.add_argument(
        "--sim-speed",
        type=float,
        default=1.0,
        metavar="X",
        help="with --sim: run the simulated devices X times faster than real time (1..20)",
    )


def add_guide_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the guide, shared with ``armtrack record --calibrate``."""
    g = p.add_argument_group("guided calibration")
    g.add_argument(
        "--reps",
        type=int,
        default=DEFAULT_REPETITIONS,
        help=f"repetitions per step (default {DEFAULT_REPETITIONS})",
    )
    g.add_argument("--yes", action="store_true", help="no keys: start, accept, redo by itself")
    g.add_argument(
        "--max-attempts", type=int, default=3, help="with --yes: attempts per step (default 3)"
    )
    g.add_argument("--save", type=Path, metavar="FILE", help="also write the calibration here")
    g.add_argument(
        "--sim-bad",
        action="append",
        metavar="STEP:KIND",
        help="with --sim: do a step badly on its first attempt; STEP forearm|rotation|abduction, "
        f"KIND {'|'.join(BAD_KINDS)} (repeatable)",
    )


def check_guide_arguments(args: argparse.Namespace) -> dict[str, str]:
    """Validate the guide options; returns the parsed ``--sim-bad`` map."""
    if not 1 <= args.reps <= 20:
        raise UserError(f"--reps {args.reps}: use 1..20 repetitions")
    if args.max_attempts < 1:
        raise UserError(f"--max-attempts {args.max_attempts}: use at least 1")
    try:
        bad = parse_bad(args.sim_bad)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if bad and not args.sim:
        raise UserError("--sim-bad only works with --sim (a simulated subject)")
    return bad


def _open_devices(args: argparse.Namespace) -> dict[str, Device]:
    devices: dict[str, Device] = {}
    try:
        if args.sim:
            for i, seg in enumerate(SEGMENTS):
                devices[seg] = open_device(
                    f"sim:{seg}", seed=args.sim_seed + i, time_scale=args.sim_speed
                )
        else:
            ports = {seg: getattr(args, seg) for seg in SEGMENTS}
            missing = [seg for seg, port in ports.items() if not port]
            if missing:
                raise UserError(
                    f"no {' and '.join('--' + m + ' PORT' for m in missing)}: the calibration "
                    "needs both IMUs (see `armtrack devices`), or use --sim"
                )
            _check_ports(args)
            for seg, port in ports.items():
                devices[seg] = open_device(
                    port, name=f"{seg} ({port})", **replay_options(args, port)
                )
        for dev in devices.values():
            dev.configure(StreamConfig(rate_hz=args.rate))
    except BaseException:
        for dev in devices.values():
            with contextlib.suppress(Exception):
                dev.close()
        raise
    return devices


def _resume(args: argparse.Namespace) -> Resume | None:
    """The earlier calibration of ``--resume SESSION`` (its subject and side become this
    run's unless given; given and different is an error), None without ``--resume``."""
    if args.redo and args.resume is None:
        raise UserError("--redo STEP needs --resume SESSION (the calibration to redo it in)")
    if args.resume is None:
        return None
    resume = load_resume(args.resume, args.redo)
    if args.side is not None and args.side != resume.side:
        raise UserError(
            f"--resume {args.resume}: that calibration is of the {resume.side} arm, not the "
            f"{args.side} one (--side)"
        )
    if args.subject is not None and resume.subject and args.subject != resume.subject:
        raise UserError(
            f"--resume {args.resume}: that calibration is of subject {resume.subject}, not "
            f"{args.subject} (--subject)"
        )
    args.side = resume.side
    args.subject = args.subject or resume.subject
    return resume


def _check_ports(args: argparse.Namespace) -> None:
    """UserError for a sensor behind a master (``PORT#N``): the guide streams one device per
    segment, and a master's sensors share one."""
    for seg in SEGMENTS:
        port = getattr(args, seg, None)
        if port and not args.sim and port.startswith("replay:") and "#" in port:
            raise UserError(
                f"--{seg} {port}: one sensor of a multi-sensor log (replay:PATH#N) cannot be "
                "calibrated with the guide yet (it follows one device per segment); record "
                "the log with `armtrack record`, or replay one file per sensor"
            )
        if port and not args.sim and split_bus(port, f"--{seg}")[1] is not None:
            raise UserError(
                f"--{seg} {port}: sensors behind a master (PORT#N) cannot be calibrated "
                "with the guide yet (it streams one device per port); connect each "
                "IMU on its own port for the calibration"
            )


def sim_subject_for(
    devices: dict[str, Any], args: argparse.Namespace, bad: dict[str, str]
) -> SimulatedSubject:
    """The simulated subject driving the simulators behind ``devices`` (sim devices only)."""
    sims = {seg: getattr(dev, "simulator", None) for seg, dev in devices.items()}
    if any(s is None for s in sims.values()):
        raise UserError("the simulated subject needs simulated devices (--sim)")
    return SimulatedSubject(
        {seg: sim.set_motion for seg, sim in sims.items()},
        stall={seg: sim.stall for seg, sim in sims.items()},
        side=args.side,
        rate_hz=args.rate,
        seed=args.sim_seed,
        repetitions=args.reps,
        bad=bad,
    )


def _open_view(args: argparse.Namespace, writer: SessionWriter, devices: dict[str, Device]):
    """A Rerun live view of the calibration (``--view``) and the guide panel drawing into it."""
    from app.review.calibration_panel import RerunGuidePanel
    from app.review.live_view import LiveView
    from app.review.record_view import parse_view_target, recording_session_info

    info = recording_session_info(writer, devices)
    view = LiveView(info, software_version=__version__, target=parse_view_target(args.view))
    try:
        view.begin_trial("calibration", "calibration", writer.t_s())
    except Exception as exc:  # no viewer binary, unreachable URL, unwritable folder
        raise UserError(f"--view {args.view}: cannot open the Rerun view ({exc})") from None
    ids = {seg: d.identity.device_id for seg, d in devices.items()}
    return view, RerunGuidePanel(view, rate_hz=args.rate, device_ids=ids)


def calibrate_before_trials(
    args: argparse.Namespace,
    writer: SessionWriter,
    live: LiveSamples,
    devices: dict[str, Device],
    bad: dict[str, str],
    *,
    listeners: list[Any] | None = None,
) -> bool:
    """The calibration part of ``armtrack record --calibrate``: the guide on the session being
    recorded (the conversation on stderr, stdout stays the session folder). The simulated
    devices get their task motion back afterwards. ``listeners``: more guide listeners (e.g.
    the live view's guide panel). Returns whether both sensors were calibrated. Ctrl-C during
    the guide quits it like ``q`` (the accepted steps are saved); the caller then finds
    ``writer.meta["calibration"]["interrupted"]`` true; after ``q`` (or Ctrl-C) ``"quit"`` is
    true and ``armtrack record --calibrate`` records no trials.
    """
    ui = TerminalUI(out=sys.stderr)
    listeners = list(listeners or [])
    subject_sim = None
    saved_motion: dict[str, Any] = {}
    if args.sim:
        subject_sim = sim_subject_for(devices, args, bad)
        listeners.append(subject_sim)
        saved_motion = {seg: dev.simulator.motion for seg, dev in devices.items()}
    try:
        with ui:
            result, cal = run_session_calibration(
                writer,
                live,
                side=args.side,
                rate_hz=args.rate,
                ui=ui,
                repetitions=args.reps,
                auto=args.yes or args.duration is not None,
                max_attempts=args.max_attempts,
                listeners=listeners,
                device_ids={seg: d.identity.device_id for seg, d in devices.items()},
                truth=subject_sim.truth if subject_sim else None,
                save_to=args.save,
            )
            ui.print(format_result(result))
            if not cal.complete and not writer.meta["calibration"].get("quit"):
                ui.print("armtrack: the calibration is incomplete; recording the trials anyway")
    finally:
        for seg, motion in saved_motion.items():
            devices[seg].simulator.set_motion(motion)
    return cal.complete


def result_json(result: Any, cal: Any, folder: Path) -> dict[str, Any]:
    """The ``--json`` object: per sensor its segment, R_SF, quality (and error_deg with --sim)."""
    doc = cal.to_dict()
    sensors = []
    for seg in SEGMENTS:
        s = doc["sensors"].get(seg)
        if s is None:
            continue
        sensors.append({"segment": seg, **s})
    return {
        "session": str(folder),
        "calibration_file": str(Path(folder) / "calibration.json"),
        "side": cal.side,
        "complete": cal.complete,
        "verdict": cal.verdict,
        "sensors": sensors,
        "errors": result.errors,
        "steps": doc["steps"],
    }


def run(args: argparse.Namespace) -> int:
    bad = check_guide_arguments(args)
    if not 1 <= args.rate <= 2000:
        raise UserError(f"--rate {args.rate}: use 1..2000 Hz")
    if not 1.0 <= args.sim_speed <= 20.0:
        raise UserError(f"--sim-speed {args.sim_speed}: use 1..20 (times real time)")
    if args.sim_speed != 1.0 and not args.sim:
        raise UserError(f"--sim-speed {args.sim_speed} only works with --sim (simulated devices)")
    # everything is checked before any device opens or any folder is made (issue 16)
    resume = _resume(args)
    subject = check_subject(args)
    check_segments(args)
    _check_ports(args)
    side = check_side(args)
    out_root = args.out or DEFAULT_OUT
    check_out_folder(out_root)
    print_side_note(args)
    args.side = side
    ports = [] if args.sim else [p for p in (args.upper, args.forearm) if p]
    time_scale = replay_time_scale(args, ports)
    with contextlib.suppress(AttributeError, ValueError):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    def _term(*_: object) -> None:  # outside the guide a stop request ends like Ctrl-C
        raise KeyboardInterrupt

    with contextlib.suppress(ValueError):
        signal.signal(signal.SIGTERM, _term)
    # with --json, stdout holds the JSON object only: the conversation goes to stderr
    ui_out = sys.stderr if args.json else sys.stdout
    devices = _open_devices(args)
    clock = recording_clock(devices.values())  # simulators on a virtual clock: theirs
    writer = rec = view = None
    clean, reason = False, "error"
    result = cal = None
    try:
        with session_write_errors(out_root):
            folder = make_session_folder(out_root, subject)
            # simulated devices run --sim-speed times faster: session.json says so (time_scale)
            # and every time in it is simulated seconds, as processing reads them
            writer = SessionWriter(
                folder,
                subject=subject,
                side=args.side,
                software_version=__version__,
                time_scale=args.sim_speed if args.sim else time_scale,
                clock=clock,
            )
        if resume is not None:
            ids = {seg: d.identity.device_id for seg, d in devices.items()}
            other = [
                f"{seg} {resume.device_ids.get(seg)} (now: {ids[seg]})"
                for seg in ids
                if resume.device_ids.get(seg) and resume.device_ids.get(seg) != ids[seg]
            ]
            if other:
                print(
                    f"armtrack: warning: --resume {args.resume} was recorded with other devices: "
                    f"{', '.join(other)}; the kept steps hold only for the sensors they were "
                    "done with, placed as they were",
                    file=sys.stderr,
                )
        live = LiveSamples(clock=clock)
        tees = {}
        for seg, dev in devices.items():
            writer.add_opened_device(seg, dev)
            tees[seg] = live.tee(seg, dev)
        ui = TerminalUI(out=ui_out)
        rec = Recorder(writer, tees, status_out=None, on_event=ui.print, clock=clock)
        live.poller = rec.poll
        listeners: list[Any] = []
        subject_sim = None
        if args.sim:
            subject_sim = sim_subject_for(devices, args, bad)
            listeners.append(subject_sim)
        source: Any = live
        view = None
        if args.view:
            view, panel = _open_view(args, writer, devices)
            listeners.append(panel)
            source = panel.source(live, writer.t_s)
        for dev in devices.values():
            dev.start()
        clock = replay_clock(devices, writer.t_s)  # replays: the recording's own time
        try:
            with ui:
                result, cal = run_session_calibration(
                    writer,
                    source,
                    side=args.side,
                    rate_hz=args.rate,
                    ui=ui,
                    repetitions=args.reps,
                    auto=args.yes,
                    max_attempts=args.max_attempts,
                    listeners=listeners,
                    device_ids={seg: d.identity.device_id for seg, d in devices.items()},
                    truth=subject_sim.truth if subject_sim else None,
                    settings=GuideSettings(),
                    save_to=args.save,
                    resume=resume,
                    clock=clock,
                )
                ui.print(format_result(result))
            clean, reason = True, "calibration finished"
            if writer.meta["calibration"]["interrupted"]:
                by = writer.meta["calibration"].get("interrupted_by") or "Ctrl-C"
                reason = f"calibration stopped by {by}; accepted steps kept"
        except KeyboardInterrupt:
            clean, reason = True, "stopped by the user (Ctrl-C)"
            raise
        except RecordingStopped as exc:
            reason = str(exc)
            raise UserError(str(exc)) from None
    finally:
        if view is not None:
            with contextlib.suppress(Exception):
                view.end_trial(writer.t_s())
            view.close()
        if rec is not None:
            with contextlib.suppress(Exception):
                rec.poll()
            rec.close()
        close_quietly(devices.values())
        if writer is not None:
            with contextlib.suppress(OSError):
                writer.finish(clean=clean, reason=reason)
    if args.json:
        print(json.dumps(result_json(result, cal, writer.folder), indent=2))
    else:
        print(f"session: {writer.folder}")
        print(f"calibration file: {Path(writer.folder) / 'calibration.json'}")
    return 0 if cal.complete else 1
