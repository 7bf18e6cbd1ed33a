"""Checks shared by ``armtrack record`` and ``armtrack calibrate``, run before any device opens
and before any folder is made: a refused command creates nothing (issue 16).

Every check raises :class:`app.errors.UserError` with one line saying what is wrong and what to
type instead; none of them touches the file system except to look.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from app.calibration.steps import STEP_KEYS
from app.errors import UserError
from app.recording.session_writer import check_subject_code
from app.segments import SEGMENTS

__all__ = [
    "add_subject_side_arguments",
    "check_out_folder",
    "check_segments",
    "check_side",
    "check_subject",
    "check_trial_names",
]

MAX_TRIAL_NAME = 100


def add_subject_side_arguments(p: argparse.ArgumentParser) -> None:
    """``--subject`` and ``--side`` of ``armtrack record`` and ``armtrack calibrate`` (checked by
    :func:`check_subject` and :func:`check_side`)."""
    p.add_argument("--subject", help="subject code (no names); default SIM01 with --sim")
    p.add_argument(
        "--side",
        choices=("left", "right"),
        help="the arm the sensors are on: required for real devices (with --sim: right, "
        "and it says so)",
    )


def check_subject(args: argparse.Namespace) -> str:
    """The subject code (``SIM01`` with ``--sim`` when none is given); UserError for a missing
    code or one that is not a plain code (a path, a name with spaces, ...)."""
    subject = args.subject if args.subject is not None else ("SIM01" if args.sim else None)
    if subject is None:
        raise UserError("--subject CODE is required (a subject code, no names)")
    try:
        check_subject_code(subject)
    except ValueError as exc:
        raise UserError(f"--subject: {exc}") from None
    return subject


def check_side(args: argparse.Namespace) -> str:
    """``--side``; required for real devices. With ``--sim`` a missing side is a right arm, and
    :func:`side_note` says so."""
    if args.side is not None:
        return args.side
    if args.sim:
        return "right"
    raise UserError(
        "--side left or --side right is required for real devices (which arm the sensors are "
        "on: it decides the signs of the elbow angles)"
    )


def side_note(args: argparse.Namespace) -> str | None:
    """The line the simulator prints when it chose the side itself (None otherwise)."""
    if args.side is None and args.sim:
        return "armtrack: no --side given: simulating a right arm (give --side left for a left one)"
    return None


def print_side_note(args: argparse.Namespace) -> None:
    note = side_note(args)
    if note:
        print(note, file=sys.stderr, flush=True)


def check_segments(args: argparse.Namespace) -> None:
    """Both arm segments (``--upper`` and ``--forearm``), unless simulated."""
    if args.sim:
        return
    missing = [seg for seg in SEGMENTS if not getattr(args, seg, None)]
    if missing:
        raise UserError(
            f"no {' and no '.join('--' + m + ' PORT' for m in missing)}: armtrack needs both "
            "sensors, --upper PORT and --forearm PORT (see `armtrack devices`), or --sim"
        )


def check_trial_names(names: list[str]) -> list[str]:
    """The ``--trial`` names, stripped; UserError for an empty or unprintable name, a name given
    twice, or the name of a calibration trial (``calib_forearm``, ...: processing would take the
    task trial for a calibration)."""
    out: list[str] = []
    for raw in names:
        name = raw.strip()
        if not name or len(name) > MAX_TRIAL_NAME or not name.isprintable():
            raise UserError(
                f"--trial {raw!r}: give a trial name of 1 to {MAX_TRIAL_NAME} printable "
                'characters, e.g. "pouring"'
            )
        if name in STEP_KEYS:
            raise UserError(
                f"--trial {name}: {name!r} is the name of a calibration trial; record the "
                "calibration with --calibrate (or `armtrack calibrate`) and give the task "
                "trials other names"
            )
        if name in out:
            raise UserError(f"--trial {name}: trial {name!r} is given twice; give each one name")
        out.append(name)
    return out


def check_out_folder(out_root: Path) -> None:
    """UserError unless ``out_root`` is a writable folder or could be created as one: looked at,
    not created (the session folder is made once every check passed and the devices opened)."""
    p = Path(out_root)
    probe = p
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise UserError(
            f"cannot write the session folder under {out_root}: {probe} is a file, not a "
            "folder; choose a writable folder with --out"
        )
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UserError(
            f"cannot write the session folder under {out_root}: {probe} is not writable; "
            "choose a writable folder with --out"
        )
