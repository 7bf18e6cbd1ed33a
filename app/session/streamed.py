"""A long recording's devices decoded and time-synced in memory that does not hold its samples.

``app.session.reader.load_session`` decodes every field of every frame into memory (with the raw
bytes), ~280 MB per hour of two IMUs at 100 Hz. For devices logged as Xbus ``.mtb`` files with
their ``.times`` sidecar (MTData2 frames, also sensors behind a master), ``load_device_streams``
gives the same ``DeviceStream``s, the same clock models and the same sync reports without that:

1. **scan**: each ``.mtb`` is memory-mapped and decoded ``SCAN_CHUNK`` bytes at a time
   (``devices.xbus.decode.Decoder``, as ``armtrack decode --json`` does; each chunk's mapped
   pages are given back once decoded). Of every inertial frame (MTData2 with acceleration and
   rate of turn) only what the clock fit and the hardware-sync alignment use is kept: its byte
   offset, PacketCounter and SampleTimeFine, StatusWord, TriggerIn records, receive time, and
   whether it had a magnetometer and an orientation. Acc, gyr and mag are not kept;
2. **sync**: ``app.session.sync.session_device_syncs`` and ``aligned_reports`` on those
   compact frames, exactly as on a whole decode (the ``DeviceData`` here hold only inertial
   frames, their index given as ``inertial``, and no ``frame_end`` or read log);
3. **rows**: each ``DeviceStream`` holds its host times and, per sample, its frame's byte
   offset; ``acc``, ``gyr``, ``mag`` (and ``quat``) are :class:`FrameColumn` objects that read
   and decode again the frames of the rows asked for (a calibration trial, an estimation
   window, a block of the results being written), never the whole stream at once.

So what stays in memory per sample is its host time and offset (16 bytes per device) plus, while
the clocks are fitted, the compact frames (~60 bytes). Other raw formats (HID reports, XDF,
MT Manager exports, legacy MTData) are read by the whole-file path (``can_stream`` says which).
Damage is reported as the whole-file path reports it (``app.session.reader``'s warnings: a
truncated log, bytes without a receive time, frames without one); a raw file that changed
between the scan and a later read is a ``UserError``.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import mmap
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import UserError
from app.session.reader import (
    DeviceData,
    Session,
    _time_scale,
    frame_ends,
    receive_records,
    receive_seconds,
    session_trials,
)
from app.session.session_json import read_session_json
from devices.timesync.hwsync import SYNC_IN_MARKER, SYNC_OUT_MARKER
from devices.xbus import BID_MASTER, MID
from devices.xbus.decode import Decoded, Decoder, Samples, decode_bytes

__all__ = [
    "SCAN_CHUNK",
    "FrameColumn",
    "FrameSource",
    "ScannedSession",
    "can_stream",
    "give_back_memory",
    "scan_session",
]

SCAN_CHUNK = 16 << 20  #: bytes of a raw log decoded at once by the scan (a page multiple)
_HAS_MAG, _HAS_QUAT = 1, 2  # bits of the per-frame flags
_TRIGGERS = ("trigger_in1", "trigger_in2", "trigger_in3")


def give_back_memory() -> None:
    """Return the C heap's free pages to the system (glibc's ``malloc_trim``; elsewhere
    nothing). Arrays of a few MB come from the heap once glibc has raised its mmap threshold,
    and a heap fragmented by many of them keeps their pages resident after they are freed
    (measured after decoding and syncing an 8-h shift: 260 MB of 490 MB resident)."""
    global _TRIM
    if _TRIM is None:
        try:
            _TRIM = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
        except (OSError, AttributeError):
            _TRIM = False
    if _TRIM:
        _TRIM(0)


_TRIM: Any = None


def can_stream(meta: dict[str, Any], segments: tuple[str, ...]) -> bool:
    """Whether every device of ``segments`` (and every device sharing a log with one of them)
    is a plain Xbus log (``files`` with ``mtb`` and ``times``, no other ``raw_format``)."""
    devs = {d.get("segment"): d for d in meta.get("devices", [])}
    logs = {devs[s]["files"].get("mtb") for s in segments if s in devs and devs[s].get("files")}
    for d in meta.get("devices", []):
        files = d.get("files") or {}
        if d.get("segment") not in segments and files.get("mtb") not in logs:
            continue
        if d.get("raw_format") or "exports" in files or not files.get("mtb"):
            return False
        if not files.get("times"):
            return False
    return True


def _drop_pages(mm: mmap.mmap, start: int, length: int) -> None:
    """Give back the mapped pages of [start, start + length) (they stay in the page cache)."""
    advice = getattr(mmap, "MADV_DONTNEED", None)
    if advice is None:
        return
    a = start - start % mmap.PAGESIZE
    with contextlib.suppress(OSError, ValueError):
        mm.madvise(advice, a, max(0, min(len(mm), start + length) - a))


def _map(path: Path) -> mmap.mmap | None:
    with open(path, "rb") as fh:
        if fh.seek(0, 2) == 0:
            return None
        return mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)


class _NotStreamable(Exception):
    """The log holds frames the streamed path does not decode (legacy MTData)."""


class _Column:
    """A column filled chunk by chunk into one buffer (grown by a quarter when full), so the
    whole column never exists twice and no heap is left fragmented by many small pieces."""

    def __init__(self, capacity: int, dtype, width: int = 0) -> None:
        self.buf = np.empty((capacity, width) if width else capacity, dtype=dtype)
        self.n = 0

    def add(self, values: np.ndarray) -> None:
        m = values.shape[0]
        if self.n + m > self.buf.shape[0]:
            grown = np.empty(
                (max(self.n + m, self.buf.shape[0] * 5 // 4 + 1024), *self.buf.shape[1:]),
                dtype=self.buf.dtype,
            )
            grown[: self.n] = self.buf[: self.n]
            self.buf = grown
        self.buf[self.n : self.n + m] = values
        self.n += m

    def array(self) -> np.ndarray:
        return self.buf[: self.n]


_COMPACT = {
    "offset": np.int64,
    "packet_counter_raw": np.int64,
    "sample_time_fine_raw": np.int64,
    "sample_time_fine": np.int64,
    "status_word": np.int64,
    "receive_s": np.float64,
    "flags": np.uint8,
}


class _Frames:
    """The compact inertial frames of one bus id of a log, collected chunk by chunk."""

    def __init__(self, capacity: int) -> None:
        self.cols = {k: _Column(capacity, dt) for k, dt in _COMPACT.items()}
        self.records: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}

    def add(self, s: Samples, arr: np.ndarray, reads_t: np.ndarray, read_end: np.ndarray) -> None:
        """The inertial frames of the decoded chunk ``s`` (see the module docstring)."""
        rows = np.flatnonzero(
            (s.mid == MID.MTData2) & np.isfinite(s.acc).all(axis=1) & np.isfinite(s.gyr).all(axis=1)
        )
        n0 = self.cols["offset"].n
        flags = np.where(np.isfinite(s.mag[rows]).all(axis=1), _HAS_MAG, 0).astype(np.uint8)
        flags |= np.where(np.isfinite(s.quat[rows]).all(axis=1), _HAS_QUAT, 0).astype(np.uint8)
        c = self.cols
        c["offset"].add(s.offset[rows])
        c["packet_counter_raw"].add(s.packet_counter_raw[rows])
        c["sample_time_fine_raw"].add(s.sample_time_fine_raw[rows])
        c["sample_time_fine"].add(s.sample_time_fine[rows])
        c["status_word"].add(s.status_word[rows])
        c["receive_s"].add(receive_seconds(reads_t, read_end, frame_ends(arr, s.offset[rows])))
        c["flags"].add(flags)
        remap = np.full(len(s), -1, dtype=np.int64)
        remap[rows] = np.arange(rows.size) + n0
        for k in _TRIGGERS:
            if k in s.records:
                r, v = s.records[k]
                keep = remap[r] >= 0
                self.records.setdefault(k, []).append((remap[r][keep], v[keep]))

    def result(self, bid: int) -> tuple[Samples, np.ndarray, np.ndarray]:
        """(Samples of the inertial frames, their receive times, their flags). The Samples has
        no acc, gyr or mag, its unwrapped PacketCounter is not kept (-1: absent; the clock fit
        unwraps the counter as sent), and its StatusWord only when it has sync markers."""
        c = {k: v.array() for k, v in self.cols.items()}
        n = c["offset"].size
        sw = c["status_word"]
        markers = (np.where(sw < 0, 0, sw) & (SYNC_IN_MARKER | SYNC_OUT_MARKER)).any()
        fields = {"status_word": sw} if markers else {}
        recs = {
            k: (np.concatenate([r for r, _ in v]), np.concatenate([x for _, x in v]))
            for k, v in self.records.items()
        }
        absent = np.broadcast_to(np.int64(-1), (n,))
        smp = Samples(
            bid,
            c["offset"],
            np.broadcast_to(np.uint8(MID.MTData2), (n,)),
            c["packet_counter_raw"],
            absent,
            c["sample_time_fine_raw"],
            c["sample_time_fine"],
            fields,
            recs,
        )
        return smp, c["receive_s"], c["flags"]


def _scan_log(path: Path, reads_t: np.ndarray, read_end: np.ndarray) -> tuple[dict, Decoded]:
    """bus id -> _Frames of a whole log, and a Decoded holding its totals only (no samples)."""
    mm = _map(path)
    per_bid: dict[int, _Frames] = {}
    totals = Decoded()
    if mm is None:
        return {}, totals
    try:
        arr = np.frombuffer(mm, dtype=np.uint8)
        dec = Decoder(log_file=True)
        pieces: list[Decoded] = []
        for a in range(0, arr.size + 1, SCAN_CHUNK):
            part = dec.feed(arr[a : a + SCAN_CHUNK]) if a < arr.size else dec.flush()
            for bid, s in part.devices.items():
                if (s.mid == MID.MTData).any():
                    raise _NotStreamable(path)
                if bid not in per_bid:  # room for the whole log at this chunk's density
                    done = max(1, min(arr.size, a + SCAN_CHUNK))
                    per_bid[bid] = _Frames(int(len(s) * arr.size / done * 1.02) + 1024)
                per_bid[bid].add(s, arr, reads_t, read_end)
            part.devices = {}
            pieces.append(part)
            if a < arr.size:
                _drop_pages(mm, a, SCAN_CHUNK)
        totals = Decoded.concat(pieces)
        del arr, dec
    finally:
        with contextlib.suppress(BufferError):
            mm.close()  # a view still alive keeps it open until it goes
    return per_bid, totals


def _device(
    folder: Path, d: dict[str, Any], t0_ns: int, scale: float, cache: dict
) -> tuple[DeviceData, np.ndarray, int]:
    """One device of the session as compact inertial frames (see the module docstring), each
    frame's flags (``_HAS_MAG``, ``_HAS_QUAT``) and the bus id its frames are of."""
    seg = d["segment"]
    mtb, times = folder / d["files"]["mtb"], folder / d["files"]["times"]
    try:
        size = mtb.stat().st_size
    except OSError as exc:
        raise UserError(f"{mtb}: cannot read the raw data of device {seg} ({exc})") from None
    rec, warnings = receive_records(mtb.name, times, size, d)
    reads_t = (rec["t_host_ns"] - t0_ns) / 1e9
    if scale != 1.0:
        reads_t *= scale
    read_end = rec["offset"] + rec["nbytes"]
    if mtb.name not in cache:
        try:
            cache[mtb.name] = _scan_log(mtb, reads_t, read_end)
        except OSError as exc:
            raise UserError(f"{mtb}: cannot read the raw data of device {seg} ({exc})") from None
    per_bid, totals = cache[mtb.name]
    bus_id = d.get("bus_id")
    if bus_id is not None:
        bid = int(bus_id)
        if bid not in per_bid:
            have = ", ".join(str(b) for b in sorted(per_bid)) or "none"
            warnings.append(f"{mtb.name}: no frames of bus id {bus_id} (bus ids found: {have})")
    else:
        bid = BID_MASTER if BID_MASTER in per_bid or not per_bid else min(per_bid)
    frames = per_bid.pop(bid, None) or _Frames(0)  # each bus id is one device's
    smp, recv, flags = frames.result(bid)
    del frames
    dev = DeviceData(
        seg,
        d,
        totals,
        smp,
        recv,
        np.zeros(0, np.int64),
        np.zeros(0, dtype=[("t_s", "f8"), ("offset", "i8"), ("nbytes", "i8")]),
        warnings,
        inertial=np.flatnonzero(np.isfinite(recv)),
    )
    return dev, flags, bid


@dataclass
class ScannedSession:
    """``session``: the compact devices; per segment its frames' flags and bus id."""

    session: Session
    flags: dict[str, np.ndarray]
    bids: dict[str, int]

    @property
    def aligned(self) -> bool:
        """Whether devices are aligned with each other: sensors behind a master, or StatusWord
        sync markers or TriggerIn time stamps (``app.session.sync``'s hardware alignment)."""
        return any(
            dev.bus_id is not None or "status_word" in dev.samples.fields or dev.samples.records
            for dev in self.session.devices.values()
        )


def scan_session(folder: Path, segments: tuple[str, ...]) -> ScannedSession | None:
    """The session with compact devices (``segments`` and those sharing their logs), or None
    when one of them is not a plain Xbus log of MTData2 frames (use the whole-file path)."""
    meta = read_session_json(folder)
    if not can_stream(meta, segments):
        return None
    t0 = int(meta.get("t0_mono_ns", 0))
    scale = _time_scale(meta, folder / "session.json")
    session = Session(folder, meta, session_trials(meta), {}, [])
    out = ScannedSession(session, {}, {})
    cache: dict[str, Any] = {}
    wanted_logs = {d["files"]["mtb"] for d in meta["devices"] if d["segment"] in segments}
    try:
        for d in meta.get("devices", []):
            if d.get("segment") in segments or d.get("files", {}).get("mtb") in wanted_logs:
                dev, out.flags[d["segment"]], out.bids[d["segment"]] = _device(
                    folder, d, t0, scale, cache
                )
                dev._session = session
                session.devices[dev.segment] = dev
                session.warnings += [f"{dev.segment}: {w}" for w in dev.warnings]
    except _NotStreamable:
        return None
    return out


class FrameSource:
    """A device's acc, gyr, mag and quat for its stream's rows, decoded again on demand from
    the ``.mtb``: row i is the frame at byte ``offsets[i]`` of bus id ``bid``.

    ``rows(a, b)`` reads the bytes from the first to the last of those frames (``os.pread``:
    they pass through the page cache, not this process's memory, and a file cut meanwhile is
    an error, not a fault on a mapped page), decodes them (a fresh ``devices.xbus.decode_bytes``:
    MTData2 frames describe themselves) and keeps the last range asked for (acc and gyr of one
    range decode once)."""

    #: the longest Xbus frame: extended length 0xFFFF + header and checksum
    MAX_FRAME = 0xFFFF + 7

    def __init__(self, path: Path, bid: int, offsets: np.ndarray) -> None:
        self.path = Path(path)
        self.bid = bid
        self.offsets = offsets
        self._last: tuple[int, int, dict[str, np.ndarray]] | None = None

    def __len__(self) -> int:
        return int(self.offsets.size)

    def _changed(self, why: str) -> UserError:
        return UserError(
            f"{self.path} changed while it was processed ({why}): process the session again"
        )

    def rows(self, a: int, b: int) -> dict[str, np.ndarray]:
        """``{"acc", "gyr", "mag", "quat"}`` of rows a..b-1 (float64, (b - a, 3) / (b - a, 4))."""
        a, b = max(0, a), min(len(self), b)
        if self._last is not None and self._last[0] <= a and b <= self._last[1]:
            a0, _, cols = self._last
            return {k: v[a - a0 : b - a0] for k, v in cols.items()}
        off = self.offsets[a:b]
        if off.size == 0:
            return {
                "acc": np.zeros((0, 3)),
                "gyr": np.zeros((0, 3)),
                "mag": np.zeros((0, 3)),
                "quat": np.zeros((0, 4)),
            }
        lo, hi = int(off.min()), int(off.max())
        try:
            with open(self.path, "rb") as fh:
                size = os.fstat(fh.fileno()).st_size
                data = os.pread(fh.fileno(), max(0, min(size, hi + self.MAX_FRAME) - lo), lo)
        except OSError as exc:
            raise UserError(f"{self.path}: cannot be read again ({exc})") from None
        arr = np.frombuffer(data, dtype=np.uint8)
        end = int(frame_ends(arr, np.array([hi - lo]))[0]) if arr.size > hi - lo + 5 else -1
        if end < 0 or end > arr.size:
            raise self._changed(f"it is shorter than the {hi + 6} bytes the first pass read")
        s = decode_bytes(arr[:end], log_file=True).devices.get(self.bid)
        want = off - lo
        pos = np.searchsorted(s.offset, want) if s is not None and len(s) else want
        if (
            s is None
            or not len(s)
            or not np.array_equal(s.offset[np.minimum(pos, len(s) - 1)], want)
        ):
            raise self._changed("frames are not where the first pass found them")
        cols = {"acc": s.acc[pos], "gyr": s.gyr[pos], "mag": s.mag[pos], "quat": s.quat[pos]}
        self._last = (a, b, cols)
        return cols

    def column(self, name: str) -> FrameColumn:
        return FrameColumn(self, name, 0, len(self))


class FrameColumn:
    """One field of a :class:`FrameSource`'s rows a..b-1, read when it is used: an array-like
    (``shape``, ``dtype``, ``len``; ``np.asarray`` decodes it whole, a slice gives another
    FrameColumn, an index array decodes the rows it spans); ``blocks(rows)`` yields it a piece
    at a time (``app.processing.streamed_files.write_npz`` writes it so)."""

    def __init__(self, source: FrameSource, name: str, a: int, b: int) -> None:
        self.source, self.name, self.a, self.b = source, name, a, b
        self.width = 4 if name == "quat" else 3

    @property
    def shape(self) -> tuple[int, int]:
        return (self.b - self.a, self.width)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.float64)

    ndim = 2

    def __len__(self) -> int:
        return self.b - self.a

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = self.source.rows(self.a, self.b)[self.name]
        return out if dtype is None else out.astype(dtype, copy=False)

    def __getitem__(self, key):
        n = len(self)
        if isinstance(key, slice) and key.step in (None, 1):
            i0, i1, _ = key.indices(n)
            return FrameColumn(self.source, self.name, self.a + i0, self.a + max(i0, i1))
        idx = np.asarray(key)
        if idx.dtype.kind in "iu" and idx.ndim == 1:
            if idx.size == 0:
                return np.zeros((0, self.width))
            idx = np.where(idx < 0, idx + n, idx)
            lo, hi = int(idx.min()), int(idx.max()) + 1
            block = self.source.rows(self.a + lo, self.a + hi)[self.name]
            return block[idx - lo]
        return np.asarray(self)[key]

    def blocks(self, rows: int) -> Iterator[np.ndarray]:
        """The column ``rows`` rows at a time, in order."""
        for i in range(self.a, self.b, rows):
            yield self.source.rows(i, min(self.b, i + rows))[self.name]
