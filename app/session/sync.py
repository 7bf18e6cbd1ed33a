"""The sync report of a recorded session: every device's clock against the host clock.

For each device of a session the inertial frames (MTData2 with acceleration and rate of turn)
are put on host time by ``devices.timesync.sync_device`` from their SampleTimeFine (or
PacketCounter) and receive times; the per-device :class:`devices.timesync.SyncReport` says how
the device clock relates to the host (drift, offset), how irregularly its data arrived
(jitter), its gaps, and how well it is aligned with the other devices.

The report is stored in ``session.json`` under ``"sync"`` (written atomically, only for a
session that ended, so it never races the recorder) together with the size of each raw file it
was computed from; ``armtrack inspect`` shows it, and computes and stores it when it is missing
or stale. The raw files are only read.

Scaled sessions: a session of simulated devices run ``time_scale`` times faster than real time
(``armtrack demo``) is synchronised on session seconds, i.e. the *simulated* host clock (host
seconds × ``time_scale``), which is the time base the simulated devices' own clocks run on. So
``drift_ppm`` and ``offset_s`` are those of the device clock against the simulated host clock
(the drift the simulator was given), and every duration of the report (``jitter_ms``,
``alignment_uncertainty_ms``, ``model_uncertainty_ms``, ``gap_total_s``, gap times) is in
simulated time: divide by ``time_scale`` for wall-clock time (a 4 ms USB latency shows as
24 ms at ×6). The report then carries ``"time_scale"`` to say so.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from app.atomic import write_json_atomic
from app.errors import UserError
from app.session.imported import IMPORTED
from app.session.reader import DeviceData, Session
from app.session.session_json import SESSION_FILE, read_session_json
from devices.counters import SAMPLE_TIME_FINE_HZ
from devices.timesync import DeviceSync, SyncReport, sync_device
from devices.timesync.hwsync import (
    SYNC_IN_MARKER,
    SYNC_OUT_MARKER,
    align_on_markers,
    marker_frames,
    shared_counter_sync,
)
from devices.timesync.report import NOT_MEASURED
from devices.xbus import MID

__all__ = [
    "SYNC_FORMAT",
    "compute_session_sync",
    "device_sync",
    "inertial_frames",
    "session_device_syncs",
    "session_sync",
    "trigger_device_times",
]

TRIGGER_TICK_S = 1.0 / SAMPLE_TIME_FINE_HZ  # a TriggerIn stamp counts SampleTimeFine ticks
# 2: drift_uncertainty_ppm; 3: maximum-likelihood clock fit, clock_fit (older: recomputed)
SYNC_FORMAT = "armtrack-sync/4"  # 4: an imported device's clock figures are not measured


def inertial_frames(dev: DeviceData) -> tuple[np.ndarray, np.ndarray]:
    """Indices (into ``dev.samples``) of the inertial frames (MTData2 with acc and gyr, or the
    legacy MTData of a sensor behind a master) that have a receive time, and every frame's
    receive time (session seconds, ``dev.receive_s``)."""
    smp = dev.samples
    if len(smp) == 0:
        raise UserError(f"device {dev.segment}: no data frames to synchronise")
    if dev.inertial is not None:  # known beforehand (app.session.streamed's compact frames)
        return dev.inertial, np.asarray(dev.receive_s, dtype=np.float64)
    acc = np.asarray(smp.acc, dtype=np.float64)
    gyr = np.asarray(smp.gyr, dtype=np.float64)
    recv = np.asarray(dev.receive_s, dtype=np.float64)
    mids = (MID.MTData2, MID.MTData) if dev.bus_id is not None else (MID.MTData2,)
    inertial = (
        np.isin(np.asarray(smp.mid), mids)
        & np.all(np.isfinite(acc), axis=1)
        & np.all(np.isfinite(gyr), axis=1)
        & np.isfinite(recv)
    )
    return np.flatnonzero(inertial), recv


def device_sync(dev: DeviceData) -> DeviceSync:
    """Put one device's inertial frames on host time (session seconds).

    Raises UserError (naming the device) when it has fewer than 10 inertial frames with a
    receive time.
    """
    smp = dev.samples
    idx, recv = inertial_frames(dev)
    if idx.size < 10:
        raise UserError(
            f"device {dev.segment}: only {idx.size} inertial frames with a receive time "
            "(need 10 to fit its clock)"
        )
    stf = np.asarray(smp.sample_time_fine_raw, dtype=np.float64)[idx]
    stf[stf < 0] = np.nan
    pc = np.asarray(smp.packet_counter_raw)[idx]
    try:
        return sync_device(
            recv[idx],
            counter=pc if np.all(pc >= 0) else None,
            sample_time_fine=stf,
            rate_hz=float(dev.rate_hz or 0) or None,
            product_code=(dev.meta.get("identity") or {}).get("product_code"),
        )
    except ValueError as exc:
        raise UserError(f"device {dev.segment}: cannot fit its clock ({exc})") from None


def _align_on_hardware_markers(
    session: Session, syncs: dict[str, DeviceSync], errors: dict[str, str]
) -> None:
    """Where one device's StatusWord has SyncOut markers and another's SyncIn markers (the
    user wired SyncOut to SyncIn), map the second onto the first through the pulses: exactly
    through its TriggerIn1 time stamps when it sent them (method ``trigger``), else through
    the markers (``markers``).

    With ``"sync_wiring"`` in session.json (``armtrack record --sync-out A --sync-in B``) the
    reference is A and B must have markers: a wired device without them gets an error entry."""
    status = {}
    for seg in syncs:
        dev = session.devices[seg]
        idx, _ = inertial_frames(dev)
        sw = np.asarray(dev.samples.status_word)[idx]
        status[seg] = np.where(sw < 0, 0, sw)
    wiring = session.meta.get("sync_wiring") or {}
    wired_in = wiring.get("sync_in")
    refs = [s for s in syncs if marker_frames(status[s], SYNC_OUT_MARKER).size >= 2]
    if wiring.get("sync_out") in refs:
        refs.insert(0, wiring["sync_out"])
    elif wiring.get("sync_out") in syncs:
        errors[wiring["sync_out"]] = (
            f"device {wiring['sync_out']}: wired for SyncOut but fewer than two SyncOut "
            "markers in its StatusWord (check the cable and the sync settings)"
        )
        return
    if not refs:
        return
    ref = refs[0]
    for seg in syncs:
        if seg == ref:
            continue
        stamps = trigger_device_times(session.devices[seg], syncs[seg])
        if marker_frames(status[seg], SYNC_IN_MARKER).size < 2 and stamps.size < 2:
            if seg == wired_in:
                errors[seg] = (
                    f"device {seg}: wired for SyncIn but fewer than two SyncIn markers in its "
                    "StatusWord (check the cable and the sync settings)"
                )
            continue
        problems = []
        for trig in [stamps, None] if stamps.size >= 2 else [None]:  # markers if stamps fail
            try:
                syncs[seg] = align_on_markers(
                    syncs[ref], status[ref], syncs[seg], status[seg], other_trigger_device_s=trig
                )
                syncs[seg].reference = ref
                break
            except ValueError as exc:
                what = "TriggerIn1 time stamps" if trig is not None else "SyncIn markers"
                problems.append(f"{what} not used ({exc})")
        else:
            errors[seg] = f"device {seg}: " + "; ".join(problems)


def trigger_device_times(dev: DeviceData, ds: DeviceSync, line: int = 1) -> np.ndarray:
    """The device times (s, on ``ds.device_time_s``'s clock) of ``dev``'s TriggerIn``line``
    time stamps, at the middle of their 0.1 ms tick (the pulse came within the stamped tick);
    empty without any.

    ``ds`` is ``device_sync(dev)`` (or its aligned copy): each stamp is taken relative to the
    SampleTimeFine of the nearest inertial frame at or before its own, so it follows ``ds``'s
    unwrapping and clock segments (the decoder's unwrapped SampleTimeFine does not know about
    clock resets). A stamp must lie within the second before that frame's sample (the pulse
    came before the frame reporting it); others are dropped, so stamps in another unit or
    clock than assumed are not used (the markers are, see ``_align_on_hardware_markers``)."""
    smp = dev.samples
    trig = smp.trigger_time_s(line)
    rows = np.flatnonzero(np.isfinite(trig))
    if rows.size == 0:
        return np.zeros(0)
    idx, _ = inertial_frames(dev)
    pos = np.clip(np.searchsorted(idx, rows, side="right") - 1, 0, idx.size - 1)
    since = trig[rows] - smp.time_s[idx[pos]]  # both on the decoder's unwrapped clock
    out = ds.device_time_s[pos] + since + 0.5 / SAMPLE_TIME_FINE_HZ
    ok = np.isfinite(out) & (since > -1.0) & (since <= 0.5 / SAMPLE_TIME_FINE_HZ)
    return out[ok]


def master_groups(session: Session) -> dict[str, list[str]]:
    """Segments of sensors behind one master (Xbus Master, Awinda station), per master log
    name (session.json ``"log"``), in session order; devices on their own are left out."""
    groups: dict[str, list[str]] = {}
    for seg, dev in session.devices.items():
        if dev.bus_id is not None:
            groups.setdefault(str(dev.master), []).append(seg)
    return groups


def _align_on_shared_counter(
    session: Session, syncs: dict[str, DeviceSync], errors: dict[str, str]
) -> None:
    """Sensors behind one master share its frame counter: one clock model for all of them
    (``devices.timesync.hwsync.shared_counter_sync``, fitted on the earliest receive time of
    each counter), so frames with the same counter get the same host time in every segment.
    ``method`` becomes "shared-counter"."""
    for log, segs in master_groups(session).items():
        segs = [s for s in segs if s in syncs]
        counters: dict[int, np.ndarray] = {}
        receive: dict[int, np.ndarray] = {}
        for seg in segs:
            dev = session.devices[seg]
            idx, recv = inertial_frames(dev)
            pc = np.asarray(dev.samples.packet_counter_raw)[idx]
            if np.any(pc < 0):
                errors[seg] = f"device {seg}: frames without the master's counter ({log})"
                continue
            counters[int(dev.bus_id)] = pc  # type: ignore[arg-type]
            receive[int(dev.bus_id)] = recv[idx]  # type: ignore[arg-type]
        if not counters:
            continue
        rate = float(session.devices[segs[0]].rate_hz or 0) or syncs[segs[0]].rate_hz
        try:
            master, host = shared_counter_sync(counters, receive, rate)
        except ValueError as exc:
            for seg in segs:
                errors[seg] = f"device {seg}: shared counter of {log} not used ({exc})"
            continue
        for seg in segs:
            bid = session.devices[seg].bus_id
            if bid not in host:
                continue
            ds = syncs[seg]
            h = host[bid]
            order = ds.order[np.argsort(h[ds.order], kind="stable")]
            syncs[seg] = DeviceSync(
                **{
                    **ds.__dict__,
                    "host_time_s": h,
                    "order": order,
                    "model": master.model,
                    "method": master.method,
                }
            )


def _file_sizes(session: Session) -> dict[str, int]:
    sizes = {}
    for d in session.meta.get("devices", []):
        p = session.path / d.get("files", {}).get("mtb", f"{d['segment']}.mtb")
        sizes[d["segment"]] = p.stat().st_size if p.is_file() else -1
    return sizes


def session_device_syncs(session: Session) -> tuple[dict[str, DeviceSync], dict[str, str]]:
    """Every device of ``session`` on host time (session seconds, as ``app.session.reader`` gives
    them), aligned on hardware sync markers where they are present; also the reason for each
    device that could not be synchronised. Frames are the inertial frames with a receive time,
    in the order of ``dev.samples`` (see :func:`device_sync`)."""
    syncs: dict[str, DeviceSync] = {}
    errors: dict[str, str] = {}
    for seg, dev in session.devices.items():
        try:
            syncs[seg] = device_sync(dev)
        except UserError as exc:
            errors[seg] = str(exc)
            continue
        if dev.meta.get("plugin") == IMPORTED:  # no host clock: its "receive" times are
            syncs[seg] = replace(syncs[seg], method="imported")  # its own sample clock
    _align_on_shared_counter(session, syncs, errors)
    _align_on_hardware_markers(session, syncs, errors)
    return syncs, errors


def _exact_groups(session: Session, syncs: dict[str, DeviceSync]) -> dict[str, tuple[str, float]]:
    """Per device in an exactly aligned group: (group name, RMS time error within the group, s).

    Sensors behind one master share its counter (error 0); a device aligned through TriggerIn1
    stamps sits on its reference's timeline to within the stamp's 0.1 ms tick (taken at its
    middle: uniform error, RMS tick/√12)."""
    groups = {
        seg: (f"master:{log}", 0.0) for log, segs in master_groups(session).items() for seg in segs
    }
    for seg, ds in syncs.items():
        if ds.method == "trigger" and ds.reference in syncs:
            name = f"trigger:{ds.reference}"
            groups[seg] = groups[ds.reference] = (name, TRIGGER_TICK_S / np.sqrt(12.0))
    return groups


def aligned_reports(
    session: Session, syncs: dict[str, DeviceSync], segments: list[str] | None = None
) -> dict[str, SyncReport]:
    """Each device's :class:`SyncReport` with its alignment uncertainty against the other
    devices of ``segments`` (default: all of ``syncs``): its own model error combined with the
    largest of theirs, except within a group aligned exactly (one master: 0; TriggerIn1 stamps:
    the stamp's tick), whose members carry only the error within the group between them."""
    wanted = [s for s in (segments or list(syncs)) if s in syncs]
    exact = _exact_groups(session, syncs)
    out = {}
    for seg in wanted:
        group, within = exact.get(seg, (None, 0.0))
        others = [
            syncs[k].model_uncertainty_s
            for k in wanted
            if k != seg and (group is None or exact.get(k, (None,))[0] != group)
        ]
        rep = syncs[seg].report(0.0, max(others, default=0.0))
        if group is not None and not others and len(wanted) > 1:
            rep = replace(rep, alignment_uncertainty_ms=within * 1e3)
        if syncs[seg].method == "imported":
            rep = _not_measured(rep)
        out[seg] = rep
    return out


def _not_measured(rep: SyncReport) -> SyncReport:
    """An imported device's report: its "receive" times are its file's time stamps, so a clock
    line fitted to them is fit noise, not a measurement: drift, offset, jitter and the
    uncertainties become NaN (``None`` in JSON) and ``clock_fit`` says why."""
    nan = float("nan")
    return replace(
        rep,
        drift_ppm=nan,
        drift_uncertainty_ppm=nan,
        offset_s=nan,
        jitter_ms=nan,
        alignment_uncertainty_ms=nan,
        model_uncertainty_ms=nan,
        clock_fit=NOT_MEASURED,
    )


def compute_session_sync(session: Session) -> dict[str, Any]:
    """The session's sync report: ``{"format", "computed_utc", "mtb_bytes", "devices": {segment:
    entry or None}, "errors": {segment: message}}``; an entry is
    ``SyncReport.sync_entry()`` (drift_ppm, drift_uncertainty_ppm, offset_s, jitter_ms,
    alignment_uncertainty_ms, gaps, gap_total_s, segments, method) plus
    ``model_uncertainty_ms``, ``missing_frames``, ``duplicates``, ``out_of_order``, ``frames``,
    ``rate_hz``."""
    syncs, errors = session_device_syncs(session)
    devices: dict[str, Any] = {seg: None for seg in session.devices}
    master_of = {seg: log for log, segs in master_groups(session).items() for seg in segs}
    for seg, rep in aligned_reports(session, syncs).items():
        entry = rep.sync_entry()
        if seg in master_of:
            entry["bus_id"] = session.devices[seg].bus_id
            entry["master"] = master_of[seg]
        entry.update(
            model_uncertainty_ms=round(rep.model_uncertainty_ms, 4) if rep.measured else None,
            missing_frames=rep.missing_frames,
            duplicates=rep.duplicates,
            out_of_order=rep.out_of_order,
            frames=rep.frames,
            rate_hz=round(rep.rate_hz, 4),
        )
        devices[seg] = entry
    report = {
        "format": SYNC_FORMAT,
        "computed_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "mtb_bytes": _file_sizes(session),
        "devices": devices,
        "errors": errors,
    }
    if session.time_scale != 1.0:
        report["time_scale"] = session.time_scale  # durations are simulated (module docstring)
    return report


def session_sync(session: Session, *, store: bool = True) -> dict[str, Any]:
    """The stored sync report when it matches the raw files, else a fresh one (stored in
    ``session.json`` when ``store`` and the recording has ended)."""
    stored = session.meta.get("sync")
    if (
        isinstance(stored, dict)
        and stored.get("format") == SYNC_FORMAT
        and stored.get("mtb_bytes") == _file_sizes(session)
    ):
        return stored
    report = compute_session_sync(session)
    if store and session.meta.get("ended_utc"):
        try:
            meta = read_session_json(session.path)  # as it is now on disk
            meta["sync"] = report
            write_json_atomic(session.path / SESSION_FILE, meta)
            session.meta["sync"] = report
        except (OSError, UserError):
            pass  # a read-only or vanished session still gets its report shown
    return report
