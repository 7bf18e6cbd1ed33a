"""``armtrack record``: record a session from two (or more) IMUs, or from the simulator.

    armtrack record --upper /dev/ttyUSB0 --forearm /dev/ttyUSB1 --subject S01 --side right \
        --trial pouring --trial soup [--duration 20]
    armtrack record --sim --duration 10 --out /tmp/rec        # no prompt; prints the folder
    armtrack record ... --device hand=/dev/ttyUSB2 --device trunk=sim  # more segments
    armtrack record --sim --sim-extra 2 --task eating          # two more simulated devices

Further devices (``--device SEGMENT=PORT``, ``--sim-extra N``) are recorded exactly like the two
arm devices (raw .mtb + sidecar, session.json entry, live status, reconnects); processing uses
upper and forearm only. ``PORT`` ``sim`` (or ``sim:NAME``) is a simulated device (a still sensor
unless it is an arm segment). ``--task NAME`` is stored in session.json (top-level ``"task"`` and
on each trial recorded for it).
    armtrack record --sim --view [--calibration FILE]          # live in Rerun (record_view)
    armtrack record ... --sync-out upper --sync-in forearm      # SyncOut of one wired to SyncIn
    armtrack record --upper /dev/ttyUSB0#1 --forearm /dev/ttyUSB0#2 ...  # one Xbus Master
    armtrack record --sim --sim-master --duration 10            # a simulated master, 2 sensors
    armtrack record --sim --sim-hid [--sim-hid-drop 0.01]       # both arm segments HID hubs
    armtrack record --sim --sim-hid forearm                     # Xsens upper arm, HID forearm
    armtrack record --upper replay:S/upper.mtb --forearm replay:S/forearm.mtb --replay-speed 4
    armtrack record --sim --lsl [--lsl-in EMG]                  # Lab Streaming Layer (app.lsl)

Sensors behind one Xbus Master (or another bus master): ``PORT#N`` is the sensor on bus id N
(1, 2, ... in bus order) of the master at ``PORT``; segments naming the same ``PORT`` are one
device. Its bytes are stored once, as received, in ``master-1.mtb``/``.times`` and each segment's
session.json entry says its ``bus_id`` (``SessionWriter.add_master``); the session sync aligns
them on the master's shared frame counter. A bus id the master does not have, two segments on
one bus id, or a port given both with and without ``#N`` are refused with one line.

Hardware sync (``--sync-out SEG --sync-in SEG``): the first device emits a pulse every
``SYNC_PERIOD_S`` (StatusWord SyncOut marker), the second marks the sample at which each pulse
arrives (SyncIn marker, TriggerIndication); see ``devices.plugins.xsens_device``. The wiring is
stored in session.json under ``"sync_wiring"`` and ``app.session.sync`` aligns on the markers.

Without ``--duration`` each trial starts and ends with Enter; Ctrl-C ends the recording cleanly.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys

from app import __version__
from app.calibration.file import attach_calibration, calibration_mismatches
from app.commands._checks import (
    check_out_folder,
    check_segments,
    check_side,
    check_subject,
    check_trial_names,
    print_side_note,
)
from app.commands._record.addresses import device_addresses
from app.commands._record.calibration import given_calibration, session_calibration
from app.commands._record.checks import check_distinct_ports, check_masters, check_task, sync_wiring
from app.commands._record.opening import open_devices
from app.commands._record.options import DEFAULT_OUT, SEGMENTS, add_arguments
from app.commands._record.prompt import EndOfInput, stdin_lines, wait_enter
from app.commands._record.summary import record_summary, store_sync_report
from app.commands._record.view import open_view
from app.commands._replay import REPLAY_ENDED, replay_time_scale
from app.commands.calibrate import calibrate_before_trials, check_guide_arguments
from app.errors import UserError
from app.recording.clock import recording_clock
from app.recording.recorder import Recorder, RecordingStopped
from app.recording.session_writer import SessionWriter, make_session_folder, session_write_errors
from app.recording.tap import LiveSamples
from devices.base import close_quietly

__all__ = ["HELP", "NAME", "SEGMENTS", "add_arguments", "run"]

NAME = "record"
HELP = "record a session (raw device bytes, receive times, trials) from IMUs or the simulator"


def run(args: argparse.Namespace) -> int:
    # Everything is checked before any device opens or any folder is made (issue 16).
    if args.rate < 1 or args.rate > 2000:
        raise UserError(f"--rate {args.rate}: use 1..2000 Hz")
    if args.duration is not None and args.duration <= 0:
        raise UserError(f"--duration {args.duration}: give a positive number of seconds")
    subject = check_subject(args)
    trials = check_trial_names(args.trial or ["trial1"])
    planned, started, stopped_by = list(trials), 0, None  # for the summary at the end
    if args.sim_bad and not args.calibrate:
        raise UserError("--sim-bad needs --calibrate (it botches a calibration step)")
    bad = check_guide_arguments(args) if args.calibrate else {}
    wiring = sync_wiring(args)  # UserError for an incomplete wiring, before any device opens
    check_distinct_ports(args)  # also checks the --device names, before any device opens
    task = check_task(args.task)
    view_target = args.view_target or args.view
    check_masters(args, bool(view_target))
    check_segments(args)
    side = check_side(args)
    attached = given_calibration(args.calibration, side) if args.calibration is not None else None
    time_scale = replay_time_scale(args, device_addresses(args).values())
    calibration = (
        {seg: attached.rotation(seg) for seg in SEGMENTS} if attached is not None else None
    )
    out_root = args.out or DEFAULT_OUT
    check_out_folder(out_root)  # looked at, not created: a refused run creates nothing
    print_side_note(args)
    args.side = side
    # A file-size limit must fail the write (EFBIG), not kill the recorder.
    with contextlib.suppress(AttributeError, ValueError):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    def _term(*_: object) -> None:
        raise KeyboardInterrupt

    with contextlib.suppress(ValueError):
        signal.signal(signal.SIGTERM, _term)

    lsl = inlets = None
    if args.lsl or args.lsl_in:  # pylsl missing, or an --lsl-in stream not there: one line
        from app.lsl import require_pylsl

        require_pylsl()
        if args.lsl_in:
            from app.lsl.inlets import LslInletRecorder

            inlets = LslInletRecorder(None, args.lsl_in)
            inlets.resolve()
    devices, masters = open_devices(args)
    clock = recording_clock(devices.values())  # simulators on a virtual clock: theirs
    writer = None
    rec = None
    view = None
    clean, reason = False, "error"
    try:
        with session_write_errors(out_root):
            folder = make_session_folder(out_root, subject)
            writer = SessionWriter(  # replays at --replay-speed X: session s = original s
                folder,
                subject=subject,
                side=args.side,
                software_version=__version__,
                task=task,
                time_scale=time_scale,
                clock=clock,
            )
            for key, dev in devices.items():
                if key in masters:  # one raw log, one session.json entry per segment
                    writer.add_master(key, dev, masters[key])
                else:
                    writer.add_opened_device(key, dev)
            if wiring is not None:
                writer.meta["sync_wiring"] = wiring
                writer.save()
            if attached is not None and not args.calibrate:  # the guide writes its own
                ids = {seg: devices[seg].identity.device_id for seg in SEGMENTS if seg in devices}
                for w in calibration_mismatches(attached, args.calibration, subject, ids):
                    print(f"armtrack: warning: {w}", file=sys.stderr, flush=True)
                writer.meta["attached_calibration"] = attach_calibration(
                    writer.folder, args.calibration
                )
                writer.save()
        live = LiveSamples(clock=clock) if args.calibrate else None
        recorded = {s: live.tee(s, d) for s, d in devices.items()} if live else devices
        if view_target:
            view = open_view(view_target, args, writer, devices, calibration)
        if view is not None:  # the view sees every read (its own bounded queue)
            recorded = {s: view.tee(s, d) for s, d in recorded.items()}
        if args.lsl:
            from app.lsl.outlets import LslPublisher

            lsl = LslPublisher(
                subject=subject,
                devices={d["segment"]: (d["id"], float(args.rate)) for d in writer.meta["devices"]},
                masters=masters,  # a master's sensors: one stream each, the master's clock
                t0_mono_ns=writer.t0_mono_ns,
                time_scale=writer.time_scale,
                angles=view is not None,
            )
            recorded = {s: lsl.tee(s, d) for s, d in recorded.items()}
            writer.listeners.append(lsl.marker)
            if view is not None:
                view.on_estimates = lsl.estimates
            lsl.start()
            writer.meta["lsl_outlets"] = lsl.description()  # stream ids, LSL clock offset
            writer.save()
        if inlets is not None:
            inlets.writer = writer
            inlets.start()
        # status to sys.stderr as it is now, not the import-time default
        rec = Recorder(writer, recorded, status_out=sys.stderr, clock=clock)
        interactive = args.duration is None
        panel = []
        if view is not None:
            view.warn, view.status_line = rec.on_event, rec.status_line
            print_event = rec.on_event

            def on_event(text: str) -> None:  # disconnects and reconnects in the view too
                print_event(text)
                view.event(text.removeprefix("armtrack: "), writer.t_s())

            rec.on_event = on_event
            view.start()
            if args.calibrate:
                from app.review.calibration_panel import RerunGuidePanel

                view.begin_trial("calibration", "calibration", writer.t_s())
                ids = {seg: d.identity.device_id for seg, d in devices.items()}
                panel = [RerunGuidePanel(view, rate_hz=args.rate, device_ids=ids)]
            elif interactive:
                view.begin_trial("waiting", "idle", writer.t_s())
        if lsl is not None and args.calibrate:
            from app.lsl.outlets import LslGuideMarkers

            panel.append(LslGuideMarkers(lsl))
        for dev in devices.values():
            dev.start()
        stopped_in_calibration = False
        if live is not None:
            live.poller = rec.poll
            try:
                calibrate_before_trials(args, writer, live, devices, bad, listeners=panel)
            except KeyboardInterrupt:
                clean, reason = True, "stopped by the user (Ctrl-C) during the calibration"
                raise
            # Ctrl-C in the guide quit it like q (accepted steps saved): end here, no trials
            # q quits everything, as Ctrl-C does (issue 16): no trials after a quit guide
            stopped_in_calibration = bool(writer.meta["calibration"].get("quit"))
            if view is not None:
                view.trial_ended(writer.t_s())
                fresh = session_calibration(writer.folder)  # None when incomplete
                if fresh is not None:
                    view.set_calibration(fresh, "this session's calibration")
                elif calibration is None:
                    view.set_calibration(None)  # says so in the status
        if stopped_in_calibration:
            trials = []
            clean = True
            by = writer.meta["calibration"].get("interrupted_by") or "q"
            reason = f"stopped by {by} during the calibration; accepted steps kept"
            stopped_by = f"{by} during the calibration"
        lines = stdin_lines() if interactive and trials else None
        try:
            for name in trials:
                if (
                    interactive
                    and not wait_enter(
                        rec, lines, f"Press Enter to start trial '{name}' (Ctrl-C ends)"
                    )
                    and not rec.ended
                ):
                    raise EndOfInput
                if rec.ended:  # every replayed file reached its end
                    break
                writer.start_trial(name, task=task)
                started += 1
                rec.trial_started(name)
                if view is not None:
                    view.begin_trial(name, "task", writer.meta["trials"][-1]["start_s"])
                print(f"armtrack: trial '{name}' recording", file=sys.stderr, flush=True)
                ended = True
                if interactive:
                    ended = wait_enter(rec, lines, f"Press Enter to end trial '{name}'")
                else:
                    rec.run(args.duration)
                writer.end_trial()
                rec.trial_ended()
                if view is not None:
                    view.trial_ended(writer.meta["trials"][-1]["end_s"])
                if not ended and not rec.ended:
                    print(
                        f"armtrack: end of input: trial '{name}' ended", file=sys.stderr, flush=True
                    )
                    raise EndOfInput
                if rec.ended:
                    break
            if rec.ended:
                print(REPLAY_ENDED, file=sys.stderr, flush=True)
            if not stopped_in_calibration:
                clean, reason = True, "finished" if not rec.ended else "finished: " + REPLAY_ENDED

        except KeyboardInterrupt:
            clean, reason = True, "stopped by the user (Ctrl-C)"
            stopped_by = "Ctrl-C"
        except EndOfInput:
            clean, reason = True, "stopped at the end of input (stdin closed)"
            stopped_by = "the end of input"
        except RecordingStopped as exc:
            reason = str(exc)
            raise UserError(str(exc)) from None
        except OSError as exc:  # session.json could not be rewritten (full disk, ...)
            reason = f"cannot write {exc.filename or writer.folder}: {exc.strerror or exc}"
            raise UserError(
                f"recording stopped: {reason}; everything recorded until now is kept in "
                f"{writer.folder}"
            ) from None
    finally:
        if rec is not None:
            with contextlib.suppress(Exception):
                rec.poll()  # what arrived until the end of the last trial
            rec.close()
        close_quietly(devices.values())
        if inlets is not None:
            inlets.close()  # before the session's logs close
            print(inlets.summary(), file=sys.stderr)
        if writer is not None:
            try:
                writer.finish(clean=clean, reason=reason)
            except OSError:
                pass
            if rec is not None and not clean:  # the summary after a clean end says more
                print(rec.status_line(), file=sys.stderr)
        if view is not None:
            view.close()  # after the last poll: the view shows every frame recorded
            print(view.summary(), file=sys.stderr)
        if lsl is not None:
            lsl.close()  # after the session's end: its last trial's end marker goes out too
            print(lsl.summary(), file=sys.stderr)
    session = store_sync_report(writer.folder)
    not_recorded = planned[started:]
    for line in record_summary(writer.folder, session, not_recorded, stopped_by):
        print(line, file=sys.stderr)
    print(writer.folder)
    return 0
