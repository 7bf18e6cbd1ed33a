"""What ``armtrack record`` refuses before any device opens (one line each): sensors
behind a master with what they cannot do, two segments on one device, a bad ``--task``,
an incomplete hardware-sync wiring."""

from __future__ import annotations

import argparse
import os
from typing import Any

from app.commands._record.addresses import (
    device_addresses,
    master_groups,
    option_name,
    sim_hid_segments,
)
from app.commands._record.options import SYNC_PERIOD_S
from app.errors import UserError
from app.recording.addresses import split_bus

__all__ = ["check_distinct_ports", "check_masters", "check_task", "sync_roles", "sync_wiring"]


def check_masters(args: argparse.Namespace, view: bool) -> None:
    """UserError, before anything opens, for what sensors behind one master cannot do here:
    hardware sync between them (they already share a clock), the guided calibration and the
    live view (both follow one device per segment)."""
    sim_hid_segments(args)  # --sim-hid without --sim, or naming another segment: one line
    groups = master_groups(device_addresses(args))
    if getattr(args, "sim_master", False) and not getattr(args, "sim", False):
        raise UserError("--sim-master needs --sim (it simulates upper and forearm on one master)")
    if not groups:
        return
    behind = {seg for _port, segs in groups.values() for seg in segs}
    roles = sync_roles(args)
    if behind & set(roles):
        raise UserError(
            "--sync-out/--sync-in: sensors behind one Xbus Master already share its clock and "
            "frame counter; record them without hardware sync"
        )
    if args.calibrate or view:
        what = "--calibrate" if args.calibrate else "--view"
        raise UserError(
            f"{what} does not support sensors behind an Xbus Master yet; record without it "
            "(the session reads back, processes and reviews as usual)"
        )


def check_distinct_ports(args: argparse.Namespace) -> None:
    """UserError when two segments name the same device (the same port, or two names of one
    port such as a /dev/serial/by-id link): opening it twice would fail misleadingly. Behind a
    master (``PORT#N``) each segment needs its own bus id, and a port is either a master or a
    device of its own."""
    seen: dict[tuple[str, int | None], str] = {}
    kind: dict[str, tuple[bool, str]] = {}  # port -> (behind a master?, first option)
    for seg, address in device_addresses(args).items():
        what = option_name(seg)
        port, bus = split_bus(address, what)
        real = os.path.realpath(port) if port.startswith("/") else port
        if real in kind and kind[real][0] != (bus is not None):
            raise UserError(
                f"{kind[real][1]} and {what} both use {port}, once as a master (PORT#N) and "
                "once as a device of its own: give every sensor behind that master as "
                f"{port}#N (its bus id)"
            )
        kind.setdefault(real, (bus is not None, what))
        key = (real, bus)
        if key in seen and bus is not None:
            raise UserError(
                f"{seen[key]} and {what} both give bus id {bus} of {port}: two segments on the "
                f"same sensor; give each segment its own bus id ({port}#1, {port}#2, ...)"
            )
        if key in seen:
            raise UserError(
                f"{seen[key]} and {what} both give {port}: each segment needs its own device; "
                "give two different ports (see `armtrack devices`)"
            )
        seen[key] = what


def check_task(name: str | None) -> str | None:
    """The ``--task`` name, stripped (None without it); UserError when empty or unprintable."""
    if name is None:
        return None
    text = name.strip()
    if not text or len(text) > 100 or not text.isprintable():
        raise UserError(
            f"--task {name!r}: give a short printable name (1 to 100 characters), "
            'e.g. "eating" or "morning routine"'
        )
    return text


def sync_roles(args: argparse.Namespace) -> dict[str, str]:
    """``{segment: "out" | "in"}`` from ``--sync-out``/``--sync-in`` ({} without them)."""
    out, inp = getattr(args, "sync_out", None), getattr(args, "sync_in", None)
    if out is None and inp is None:
        return {}
    if out is None or inp is None:
        raise UserError(
            "hardware sync needs both --sync-out SEGMENT and --sync-in SEGMENT (the device "
            "whose SyncOut is wired, and the one whose SyncIn receives it)"
        )
    if out == inp:
        raise UserError(
            f"--sync-out {out} --sync-in {inp}: give two different devices (SyncOut of one is "
            "wired to SyncIn of the other)"
        )
    return {out: "out", inp: "in"}


def sync_wiring(args: argparse.Namespace) -> dict[str, Any] | None:
    """The ``"sync_wiring"`` entry of session.json (None without hardware sync)."""
    roles = sync_roles(args)
    if not roles:
        return None
    return {
        "sync_out": args.sync_out,
        "sync_in": args.sync_in,
        "sync_out_function": "IntervalTransitionMeasurement",
        "sync_in_function": "TriggerIndication",
        "pulse_period_s": SYNC_PERIOD_S,
    }
