"""A recorded session's devices on one timeline: decode, time-sync, resample onto a grid.

For every device of ``session.json`` the raw ``.mtb`` is decoded with its receive times
(``app.session.reader.load_session``), and the whole-recording clock model of ``devices.timesync``
maps the device's own sample time to host time (``app.session.sync.session_device_syncs``,
aligned on hardware sync markers where present). The result is each device's samples on
**session seconds**, and, per stretch of the session (a trial), all devices resampled onto one
uniform grid with the integrated gyroscope rotation preserved and gaps marked
(``devices.timesync.resample``).

Session seconds: ``(t_host_ns - t0_mono_ns) / 1e9 × time_scale`` where ``time_scale`` comes from
``session.json`` (1 for real devices; a simulated session recorded faster than real time, as
``armtrack demo`` does, states its scale there, and every time in ``session.json`` is already in
session seconds). ``app.session.reader.load_session`` gives every receive time on it already;
nothing here scales again. Units: acc m/s², gyr rad/s, mag device units (Xsens a.u.), sensor
coordinates. The raw files are only read.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import UserError
from app.session.reader import DeviceData, load_session, session_folder
from app.session.session_json import SESSION_FILE, read_session_json
from app.session.streamed import (
    _HAS_MAG,
    _HAS_QUAT,
    FrameSource,
    ScannedSession,
    give_back_memory,
    scan_session,
)
from app.session.sync import aligned_reports, device_sync, inertial_frames, session_device_syncs
from devices.timesync import DeviceSync, SyncReport
from devices.timesync.resample import Resampled, grid_usable, resample_imu, uniform_grid
from devices.xbus import MID

__all__ = [
    "DeviceStream",
    "SessionMeta",
    "TrialGrid",
    "grid_signals",
    "load_session_meta",
    "load_streams",
]


@dataclass
class SessionMeta:
    """What processing needs from ``session.json`` (times in session seconds).

    ``trials``: the closed trials, by start time; ``open_trials``: those whose ``end_s`` is
    null (the recorder was killed or crashed during them, so the session did not end cleanly):
    ``app.processing.pipeline`` closes them at the last sample received."""

    folder: Path
    subject: str
    side: str
    started_utc: str
    complete: bool
    time_scale: float
    devices: list[dict[str, Any]]
    trials: list[dict[str, Any]]
    raw: dict[str, Any] = field(repr=False, default_factory=dict)
    open_trials: list[dict[str, Any]] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.folder.name


@dataclass
class DeviceStream:
    """One device's samples on session seconds, in time order, duplicates removed.

    ``time_s`` (M,); ``acc``/``gyr`` (M, 3); ``mag`` (M, 3) or None; ``sync``: its report;
    ``quat`` (M, 4): the device's own orientation estimate, sensor -> global [w, x, y, z], when
    every sample has one (an MT Manager export's Quat columns, Xsens's XKF), else None.
    """

    segment: str
    device_id: str
    rate_hz: float
    time_s: np.ndarray
    acc: np.ndarray
    gyr: np.ndarray
    mag: np.ndarray | None
    sync: SyncReport
    warnings: list[str] = field(default_factory=list)
    quat: np.ndarray | None = None

    def window(self, start_s: float, end_s: float, margin_s: float = 0.0) -> np.ndarray:
        """Indices of the samples with start_s - margin_s <= time_s <= end_s + margin_s."""
        a = np.searchsorted(self.time_s, start_s - margin_s, side="left")
        b = np.searchsorted(self.time_s, end_s + margin_s, side="right")
        return np.arange(a, b)


def load_session_meta(session_dir: Path) -> SessionMeta:
    """Read ``SESSION/session.json`` (``app.session.session_json``); UserError (naming the file)
    when missing or malformed."""
    folder = session_folder(session_dir)
    meta = read_session_json(folder)
    path = folder / SESSION_FILE
    try:
        trials = [t for t in meta["trials"] if t.get("end_s") is not None]
        open_trials = [t for t in meta["trials"] if t.get("end_s") is None]
        for t in meta["trials"]:
            float(t["start_s"])  # a trial without a start is damage
        scale = float(meta.get("time_scale") or 1.0)
        if not np.isfinite(scale) or scale <= 0:
            raise ValueError(f"time_scale {scale}")
        return SessionMeta(
            folder=folder,
            subject=str(meta.get("subject") or ""),
            side=str(meta.get("side") or "right"),
            started_utc=str(meta.get("started_utc") or ""),
            complete=bool(meta.get("complete")),
            time_scale=scale,
            devices=list(meta["devices"]),
            trials=sorted(trials, key=lambda t: float(t["start_s"])),
            raw=meta,
            open_trials=sorted(open_trials, key=lambda t: float(t["start_s"])),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{path} is incomplete or damaged ({exc!r})") from None


def _check_files(meta: SessionMeta, dev: dict[str, Any]) -> None:
    seg = dev["segment"]
    files = dev.get("files") or {}
    keys = ("mtb", "times")
    if "exports" in files:  # imported from MT Manager text exports (app.session.xsens_import)
        keys = ()
        for name in files["exports"]:
            p = meta.folder / name
            if not p.is_file():
                raise UserError(
                    f"the {seg} device's export {p} is missing: the session is incomplete "
                    "(copy the whole session folder, or import again)"
                )
    for key in keys:
        p = meta.folder / files.get(key, f"{seg}.{key}")
        if not p.is_file():
            raise UserError(
                f"the {seg} device's file {p} is missing: the session is incomplete "
                "(copy the whole session folder, or record again)"
            )


def _device_stream(meta: SessionMeta, dev: DeviceData, ds: DeviceSync) -> DeviceStream:
    """The samples of ``dev`` on the host clock of its DeviceSync ``ds`` (session seconds)."""
    smp = dev.samples
    idx, _ = inertial_frames(dev)  # the frames ds was fitted on, in order
    if ds.device_time_s.size != idx.size:  # pragma: no cover - the two must agree
        raise RuntimeError("timeline: the sync was fitted on other frames than the timeline's")
    warnings = list(dev.warnings)
    n_inertial = int(
        np.count_nonzero(
            (np.asarray(smp.mid) == MID.MTData2)
            & np.isfinite(np.asarray(smp.acc, float)).all(axis=1)
            & np.isfinite(np.asarray(smp.gyr, float)).all(axis=1)
        )
    )
    if n_inertial > idx.size:
        warnings.append(
            f"{dev.segment}: {n_inertial - idx.size} frames without a receive time were left out"
        )
    o = ds.order
    acc = np.asarray(smp.acc, float)[idx][o]
    gyr = np.asarray(smp.gyr, float)[idx][o]
    mag = np.asarray(smp.mag, float)[idx][o]
    quat = np.asarray(smp.quat, float)[idx][o]
    return DeviceStream(
        segment=dev.segment,
        device_id=str(dev.device_id or dev.segment),
        rate_hz=ds.rate_hz,
        time_s=ds.host_time_s[o],
        acc=acc,
        gyr=gyr,
        mag=mag if np.isfinite(mag).all() else None,
        sync=ds.report(),  # replaced once all devices are known (alignment uncertainty)
        warnings=warnings,
        quat=quat if quat.size and np.isfinite(quat).all() else None,
    )


def load_streams(
    meta: SessionMeta, segments: tuple[str, ...] | None = None, *, streamed: bool = True
) -> dict[str, DeviceStream]:
    """Decode and time-sync the devices of ``meta`` (only ``segments`` if given): segment ->
    DeviceStream. Hardware sync markers are used where present
    (``app.session.sync.session_device_syncs``). UserError when a device or one of its files is
    missing or unreadable, or its clock cannot be fitted.

    Xbus logs are read in bounded memory (``app.session.streamed``: the streams' ``acc``,
    ``gyr``, ``mag`` are then ``FrameColumn`` objects read from the raw log when used);
    ``streamed=False`` decodes every file whole (the same values, all in memory)."""
    devs = {d["segment"]: d for d in meta.devices}
    wanted = segments or tuple(devs)
    for seg in wanted:
        if seg not in devs:
            raise UserError(
                f"{meta.folder}/session.json has no {seg} device (it has: "
                f"{', '.join(devs) or 'none'}); a session needs both IMUs"
            )
        _check_files(meta, devs[seg])
    scanned = scan_session(meta.folder, tuple(wanted)) if streamed else None
    session = scanned.session if scanned is not None else load_session(meta.folder)
    out: dict[str, DeviceStream] = {}
    if scanned is not None and not scanned.aligned:
        syncs, errors = _one_by_one(scanned, tuple(wanted), out)
    else:
        syncs, errors = session_device_syncs(session)
    for seg in wanted:
        if seg not in syncs:
            why = errors.get(seg, "no data")
            raise UserError(f"cannot put the {seg} device of {meta.folder} on a clock: {why}")
        if scanned is None:
            out[seg] = _device_stream(meta, session.devices[seg], syncs[seg])
        elif seg not in out:
            out[seg] = _streamed_device_stream(scanned, seg, syncs[seg])
    for seg, rep in aligned_reports(session, syncs, list(wanted)).items():
        out[seg].sync = rep
    if scanned is not None:
        del session, scanned, syncs
        give_back_memory()
    return out


def _one_by_one(
    scanned: ScannedSession, wanted: tuple[str, ...], out: dict[str, DeviceStream]
) -> tuple[dict[str, DeviceSync], dict[str, str]]:
    """``session_device_syncs`` of devices that are not aligned with each other (no master, no
    hardware sync), one device at a time: its stream goes into ``out`` and its compact frames
    and the sync's per-frame arrays are let go before the next device's fit (what the reports
    need stays). Returns the syncs and the reasons of those that failed."""
    syncs: dict[str, DeviceSync] = {}
    errors: dict[str, str] = {}
    session = scanned.session
    for seg in list(session.devices):
        try:
            ds = device_sync(session.devices[seg])
        except UserError as exc:
            errors[seg] = str(exc)
            continue
        if seg in wanted:
            out[seg] = _streamed_device_stream(scanned, seg, ds)
        z = np.zeros(0)
        syncs[seg] = replace(
            ds,
            device_time_s=z,
            segment=z,
            counter=None,
            receive_s=z,
            host_time_s=z,
            causal_host_time_s=None,
            order=np.broadcast_to(np.int64(0), ds.order.shape),
        )
        dev = session.devices[seg]
        session.devices[seg] = replace(
            dev,
            samples=dev.samples.select(np.zeros(0, np.int64)),
            receive_s=z,
            inertial=np.zeros(0, np.int64),
        )
        del ds, dev
    return syncs, errors


def _streamed_device_stream(scanned: ScannedSession, seg: str, ds: DeviceSync) -> DeviceStream:
    """``_device_stream`` of a device of ``app.session.streamed``'s scan: the same times and
    sync, with acc, gyr, mag (and quat) read from the raw log when they are used."""
    dev = scanned.session.devices[seg]
    idx = dev.inertial
    if ds.device_time_s.size != idx.size:  # pragma: no cover - the two must agree
        raise RuntimeError("timeline: the sync was fitted on other frames than the timeline's")
    warnings = list(dev.warnings)
    if len(dev.samples) > idx.size:
        warnings.append(
            f"{dev.segment}: {len(dev.samples) - idx.size} frames without a receive time were "
            "left out"
        )
    rows = idx[ds.order]
    flags = scanned.flags[seg][rows]
    src = FrameSource(
        scanned.session.path / dev.meta["files"]["mtb"], scanned.bids[seg], dev.samples.offset[rows]
    )
    del rows
    return DeviceStream(
        segment=dev.segment,
        device_id=str(dev.device_id or dev.segment),
        rate_hz=ds.rate_hz,
        time_s=ds.host_time_s[ds.order],
        acc=src.column("acc"),
        gyr=src.column("gyr"),
        mag=src.column("mag") if bool(np.all(flags & _HAS_MAG)) else None,
        sync=ds.report(),
        warnings=warnings,
        quat=src.column("quat") if flags.size and bool(np.all(flags & _HAS_QUAT)) else None,
    )


def grid_signals(
    streams: dict[str, DeviceStream],
    start_s: float,
    end_s: float,
    rate_hz: float,
    *,
    max_gap_samples: int = 3,
) -> tuple[np.ndarray, dict[str, Resampled]]:
    """Every stream resampled onto the uniform grid k / rate_hz within [start_s, end_s].

    Each device is integrated from its own samples around the window (gyroscope rotation
    preserved, see ``devices.timesync.resample``); grid points in a gap of more than
    ``max_gap_samples`` missing samples, or outside a device's data, are invalid (NaN).
    """
    grid = uniform_grid(start_s, end_s, rate_hz)
    out: dict[str, Resampled] = {}
    for seg, s in streams.items():
        idx = s.window(start_s, end_s, margin_s=(max_gap_samples + 2) / s.rate_hz)
        if idx.size < 2 or grid.size < 2:
            nan = np.full((grid.size, 3), np.nan)
            out[seg] = Resampled(
                t=grid,
                gyr=nan,
                acc=nan.copy(),
                mag=None,
                quat=np.full((grid.size, 4), np.nan),
                valid=np.zeros(grid.size, bool),
            )
            continue
        out[seg] = resample_imu(
            s.time_s[idx],
            s.gyr[idx],
            grid,
            acc=s.acc[idx],
            mag=None if s.mag is None else s.mag[idx],
            max_gap_samples=max_gap_samples,
            period_s=1.0 / s.rate_hz,
        )
    return grid, out


class TrialGrid:
    """Devices on a trial's uniform grid, resampled a piece at a time when asked for.

    ``grid``: times k / rate_hz in [start_s, end_s] (``uniform_grid``); ``usable()``: the grid
    points where every device has a resampled sample with finite values (what ``grid_signals``
    would give, from the devices' times only); ``samples(a, b)``: per device the
    ``Resampled`` of grid points a..b-1, from the device's own samples around them, with the
    values ``grid_signals`` gives over the whole trial (the rate of point b-1 comes from the
    step to point b, as there). Memory: one piece, not the trial."""

    def __init__(
        self,
        streams: dict[str, DeviceStream],
        start_s: float,
        end_s: float,
        rate_hz: float,
        *,
        max_gap_samples: int = 3,
    ) -> None:
        self.streams = streams
        self.grid = uniform_grid(start_s, end_s, rate_hz)
        self.max_gap_samples = max_gap_samples

    def __len__(self) -> int:
        return int(self.grid.size)

    def _native(self, s: DeviceStream, t0: float, t1: float) -> slice:
        margin = (self.max_gap_samples + 2) / s.rate_hz
        a = int(np.searchsorted(s.time_s, t0 - margin, side="left"))
        b = int(np.searchsorted(s.time_s, t1 + margin, side="right"))
        return slice(a, b)

    def usable(self, block: int = 1 << 18) -> np.ndarray:
        """(N,) bool: every device has finite resampled values at the grid point (``block``
        grid points at a time, each with the one after it, as ``samples`` does)."""
        n = self.grid.size
        ok = np.zeros(n, bool)
        if n < 2:
            return ok
        ok[:] = True
        for a in range(0, n, block):
            # one point before (the last point's rate is the step into it) and one after
            g0 = max(0, a - 1)
            g = self.grid[g0 : min(a + block + 1, n)]
            m = min(a + block, n) - a
            for s in self.streams.values():
                i = self._native(s, float(g[0]), float(g[-1]))
                part = grid_usable(
                    s.time_s[i], g, max_gap_samples=self.max_gap_samples, period_s=1.0 / s.rate_hz
                )
                ok[a : a + m] &= part[a - g0 : a - g0 + m]
        return ok

    def samples(self, a: int, b: int) -> dict[str, Resampled]:
        """Every device resampled onto grid points a..b-1."""
        g = self.grid[a : min(b + 1, self.grid.size)]  # one more: the rate of point b-1
        m = min(b, self.grid.size) - a
        out: dict[str, Resampled] = {}
        for seg, s in self.streams.items():
            i = self._native(s, float(g[0]), float(g[-1]))
            if i.stop - i.start < 2 or g.size < 2:
                nan = np.full((m, 3), np.nan)
                out[seg] = Resampled(
                    t=g[:m],
                    gyr=nan,
                    acc=nan.copy(),
                    mag=None,
                    quat=np.full((m, 4), np.nan),
                    valid=np.zeros(m, bool),
                )
                continue
            r = resample_imu(
                s.time_s[i],
                np.asarray(s.gyr[i]),
                g,
                acc=np.asarray(s.acc[i]),
                max_gap_samples=self.max_gap_samples,
                period_s=1.0 / s.rate_hz,
            )
            out[seg] = Resampled(
                t=r.t[:m],
                gyr=r.gyr[:m],
                acc=r.acc[:m],
                mag=None,
                quat=r.quat[:m],
                valid=r.valid[:m],
            )
        return out
