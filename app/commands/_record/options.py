"""The options of ``armtrack record`` (``add_arguments``) and the constants they name."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from app.commands._checks import add_subject_side_arguments
from app.commands._replay import add_replay_argument
from app.commands.calibrate import add_guide_arguments
from app.sim.motion import MOTIONS
from devices.sim.faults import BOOT_MODES

__all__ = [
    "DEFAULT_OUT",
    "FAULT_ACTIONS",
    "MAX_DEVICES",
    "SEGMENTS",
    "SEGMENT_RE",
    "SYNC_PERIOD_S",
    "add_arguments",
]


SEGMENTS = ("upper", "forearm")


SEGMENT_RE = re.compile(r"^[a-z][a-z0-9_]{0,31}$")  #: names of further segments (--device)


MAX_DEVICES = 16


FAULT_ACTIONS = ("corrupt", "drop", "stall", "disconnect")


DEFAULT_OUT = Path("recordings")


SYNC_PERIOD_S = 0.5  #: seconds between SyncOut pulses (device time)


def add_arguments(p: argparse.ArgumentParser) -> None:
    # let "--sim-drift-ppm -40,35" through: argparse takes only plain negative numbers as values
    p._negative_number_matcher = re.compile(r"^-\d+([.,]\d*)*$|^-\.\d+$")  # type: ignore[attr-defined]
    p.add_argument(
        "--upper",
        metavar="PORT",
        help="port (or address) of the upper-arm IMU; PORT#N: the sensor on bus id N behind "
        "the Xbus Master at PORT",
    )
    p.add_argument(
        "--forearm",
        metavar="PORT",
        help="port (or address) of the forearm IMU (PORT#N: behind a master, as --upper)",
    )
    p.add_argument(
        "--device",
        action="append",
        metavar="SEGMENT=PORT",
        help="a further device on another segment, e.g. hand=/dev/ttyUSB2 or trunk=sim "
        "(repeatable; segment: a lowercase name other than upper/forearm; PORT#N: the sensor "
        "on bus id N behind the Xbus Master at PORT)",
    )
    p.add_argument("--sim", action="store_true", help="record two simulated devices")
    p.add_argument(
        "--sim-master",
        action="store_true",
        help="with --sim: upper and forearm are sensors 1 and 2 behind one simulated Xbus "
        "Master (one clock, one frame counter; the first --sim-drift-ppm/--sim-offset-s value)",
    )
    p.add_argument(
        "--sim-hid",
        nargs="?",
        const=",".join(SEGMENTS),
        metavar="SEGMENTS",
        help="with --sim: these arm segments (default upper,forearm) are simulated HID sensor "
        "hubs (hid-sensor plugin, docs/user-guide/hid.md) instead of Xsens devices",
    )
    p.add_argument(
        "--sim-hid-drop",
        type=float,
        default=0.0,
        metavar="P",
        help="with --sim-hid: chance that the hub drops a report",
    )
    p.add_argument(
        "--task", metavar="NAME", help='the task recorded, e.g. "eating" (stored in session.json)'
    )
    add_subject_side_arguments(p)
    p.add_argument(
        "--trial",
        action="append",
        metavar="NAME",
        help="trial name (repeatable, in order; each name once, not a calibration trial's name)",
    )
    p.add_argument("--duration", type=float, metavar="SECONDS", help="length of each trial")
    p.add_argument("--out", type=Path, metavar="DIR", help="folder for sessions (recordings/)")
    p.add_argument("--rate", type=int, default=100, help="sample rate in Hz (default 100)")
    p.add_argument("--baud", type=int, help="serial baud rate (default: detect)")
    add_replay_argument(p)
    p.add_argument(
        "--sync-out",
        choices=SEGMENTS,
        metavar="SEGMENT",
        help="the device whose SyncOut is wired to the other's SyncIn (upper or forearm)",
    )
    p.add_argument(
        "--sync-in",
        choices=SEGMENTS,
        metavar="SEGMENT",
        help="the device whose SyncIn receives the other's SyncOut pulses",
    )
    g = p.add_argument_group("simulator (with --sim)")
    g.add_argument(
        "--sim-drift-ppm", default="-40,35", metavar="A,B", help="clock drift per device"
    )
    g.add_argument("--sim-offset-s", default="0.5,2.0", metavar="A,B", help="device clock at boot")
    g.add_argument("--sim-burst-ms", type=float, default=0.0, help="FTDI-like burst interval (16)")
    g.add_argument("--sim-spike-prob", type=float, default=0.0, help="chance of a latency spike")
    g.add_argument("--sim-spike-ms", type=float, default=50.0, help="largest latency spike (ms)")
    g.add_argument("--sim-motion", choices=MOTIONS, default="arm", help="simulated arm or still")
    g.add_argument("--sim-scenario", default="eating", help="arm-simulator scenario")
    g.add_argument("--sim-boot", choices=BOOT_MODES, default="wakeup", help="how devices boot")
    g.add_argument("--sim-ignore-gotoconfig", type=int, default=0, metavar="N")
    g.add_argument(
        "--sim-fault",
        action="append",
        metavar="SEG:ACTION@T[:ARG]",
        help=f"fault at T s after start; ACTION in {', '.join(FAULT_ACTIONS)} (repeatable)",
    )
    g.add_argument("--sim-seed", type=int, default=0)
    g.add_argument(
        "--sim-extra",
        type=int,
        default=0,
        metavar="N",
        help="N more simulated devices (still sensors) on segments extra1..extraN",
    )
    p.add_argument(
        "--calibrate",
        action="store_true",
        help="start with the guided calibration (as `armtrack calibrate`; steps become trials)",
    )
    add_guide_arguments(p)
    lsl = p.add_argument_group("Lab Streaming Layer (pip install 'armtrack[lsl]')")
    lsl.add_argument(
        "--lsl",
        action="store_true",
        help="publish one LSL stream per device (type IMU), a marker stream and, with --view, "
        "the live angles (docs/user-guide/lsl.md)",
    )
    lsl.add_argument(
        "--lsl-in",
        action="append",
        metavar="NAME_OR_TYPE",
        help="record the foreign LSL streams of this name or type into the session "
        "(repeatable), e.g. --lsl-in EMG",
    )
    v = p.add_argument_group("live view (Rerun)")
    v.add_argument(
        "--view",
        nargs="?",
        const="spawn",
        metavar="TARGET",
        help="show the signals, trials and (with a calibration) the arm live in Rerun: a new "
        "viewer (default, needs a display), a rerun+http://HOST:PORT/proxy URL of a running "
        "one, or a folder to save the live recording in (one .rrd per trial)",
    )
    v.add_argument(
        "--view-target", metavar="TARGET", help="the same as --view TARGET (implies --view)"
    )
    p.add_argument(
        "--calibration",
        type=Path,
        metavar="FILE",
        help="a calibration.json made earlier (or its session folder): attached to the session "
        "(copied in as calibration.json, so `armtrack process` needs no --calibration) and used "
        "by the live view; with --calibrate the new calibration is used instead",
    )
