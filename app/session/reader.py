"""Reading a recorded session: ``load_session(path) -> Session``.

Everything is decoded again from the raw ``.mtb`` bytes with ``devices.xbus.decode_bytes``; the
``.times`` sidecar gives each frame its host receive time: a read at host time t delivered bytes
[offset, offset + nbytes) and every frame whose last byte lies in it was received at t.

Every time of a :class:`Session` is in **session seconds**: seconds from the session start
``t0_mono_ns`` on the host monotonic clock, times ``session.json``'s ``time_scale`` (1, and left
out, for real devices; a session of simulated devices run faster than real time, as ``armtrack
demo`` records it, states its scale, and then session seconds are simulated seconds, the
devices' own time base). The trial, event and receive times (``TrialInfo``, ``receive_s``,
``reads["t_s"]``) are all on it, so they can be compared directly; the scale is applied here,
once, and nowhere else. A session that was not ended
cleanly (crash, SIGKILL, full disk) reads back with warnings, not errors: a truncated frame at the
end is skipped, bytes without a receive-time record get NaN.

Sensors behind one master (Xbus Master) share one ``.mtb``: each segment's entry in
``session.json`` names it and the sensor's ``bus_id``, and its ``DeviceData`` holds the frames of
that bus id (the file is decoded once per session).

A HID sensor's entry (``"raw_format": "hid-reports"``, ``devices.plugins.hid_sensor``) names a
``.hid`` raw log of input reports and the report descriptor beside it; its reports are decoded
with ``devices.hid.decode`` into the same ``Samples`` (one row per gyrometer report).

Typical use::

    s = load_session("recordings/S01_20261213-101500")
    for seg, dev in s.devices.items():
        part = dev.trial("pouring")          # TrialData: samples + receive_s of that trial
        part.samples.acc, part.samples.gyr, part.samples.packet_counter, part.receive_s
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import UserError
from app.recording.rawlog import read_times
from app.session.find import is_session, list_sessions, raw_file_problems, session_folder
from app.session.session_json import read_session_json
from devices.xbus import BID_MASTER, MID
from devices.xbus.decode import Decoded, Samples, decode_bytes

__all__ = [
    "DeviceData",
    "Session",
    "TrialData",
    "TrialInfo",
    "frame_ends",
    "is_session",
    "list_sessions",
    "load_session",
    "raw_file_problems",
    "session_folder",
]


@dataclass(frozen=True)
class TrialInfo:
    """A named trial: ``start_s``/``end_s`` in seconds from the session start (end None if the
    recording stopped during the trial and was never closed); ``task``: the task it was
    recorded for (``armtrack record --task``), None if not given."""

    name: str
    start_s: float
    end_s: float | None
    task: str | None = None


@dataclass
class TrialData:
    """One device's samples of one trial (or of the whole recording)."""

    segment: str
    trial: str | None
    samples: Samples  #: devices.xbus Samples: acc (N,3) m/s², gyr (N,3) rad/s, counters, ...
    receive_s: np.ndarray  #: (N,) host receive time, session seconds (NaN: unknown)


@dataclass
class DeviceData:
    """One device of a session, fully decoded."""

    segment: str
    meta: dict[str, Any]
    decoded: Decoded  #: everything in the .mtb (all bus ids, all messages)
    samples: Samples  #: its data frames: bus id 0xFF (else the first), or its ``bus_id``
    receive_s: np.ndarray  #: (N,) host receive time of each frame, session seconds (NaN: unknown)
    frame_end: np.ndarray  #: (N,) offset one past each frame's last byte in the .mtb
    reads: np.ndarray  #: read log: t_s (session seconds), offset, nbytes per read
    warnings: list[str] = field(default_factory=list)
    #: indices of the inertial frames with a receive time when known beforehand (the compact
    #: frames of ``app.session.streamed``, which are all inertial), else None
    inertial: np.ndarray | None = None

    @property
    def device_id(self) -> str | None:
        return self.meta.get("id")

    @property
    def bus_id(self) -> int | None:
        """The sensor's bus id behind a master (session.json ``"bus_id"``), None otherwise."""
        bid = self.meta.get("bus_id")
        return None if bid is None else int(bid)

    @property
    def master(self) -> str | None:
        """The raw log shared with the other sensors of its master (``"log"``), or None."""
        return self.meta.get("log") if self.bus_id is not None else None

    @property
    def rate_hz(self) -> float | None:
        return (self.meta.get("config") or {}).get("rate_hz")

    @property
    def events(self) -> list[dict[str, Any]]:
        return list(self.meta.get("events", []))

    def all(self) -> TrialData:
        return TrialData(self.segment, None, self.samples, self.receive_s)

    def between(self, start_s: float, end_s: float | None) -> np.ndarray:
        """Boolean mask of frames received in [start_s, end_s] (session seconds)."""
        m = self.receive_s >= start_s
        if end_s is not None:
            m &= self.receive_s <= end_s
        return m

    def trial(self, trial: str | TrialInfo, session: Session | None = None) -> TrialData:
        """The frames received during ``trial`` (a name or a TrialInfo)."""
        info = trial if isinstance(trial, TrialInfo) else None
        if info is None:
            if session is None:
                session = self._session
            info = session.trial(trial)  # type: ignore[arg-type]
        mask = self.between(info.start_s, info.end_s)
        return TrialData(self.segment, info.name, self.samples.select(mask), self.receive_s[mask])

    _session: Any = None


@dataclass
class Session:
    """A session folder read back."""

    path: Path
    meta: dict[str, Any]
    trials: list[TrialInfo]
    devices: dict[str, DeviceData]
    warnings: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """True when the recording ended cleanly (finished or stopped with Ctrl-C)."""
        return bool(self.meta.get("complete"))

    @property
    def time_scale(self) -> float:
        """Session seconds per host second (``session.json`` ``time_scale``; 1 for real devices)."""
        return _time_scale(self.meta, self.path / "session.json")

    @property
    def subject(self) -> str:
        return str(self.meta.get("subject", ""))

    @property
    def side(self) -> str:
        return str(self.meta.get("side", ""))

    @property
    def task(self) -> str | None:
        """The session's task (``armtrack record --task``), None if not given."""
        task = self.meta.get("task")
        return None if task is None else str(task)

    def trial(self, name: str) -> TrialInfo:
        for t in self.trials:
            if t.name == name:
                return t
        names = ", ".join(t.name for t in self.trials) or "none"
        raise UserError(f"{self.path}: no trial named {name!r} (trials: {names})")

    def samples(self, segment: str, trial: str | None = None) -> TrialData:
        """Samples of one device, for one trial or (None) the whole recording."""
        if segment not in self.devices:
            raise UserError(
                f"{self.path}: no device for segment {segment!r} "
                f"(segments: {', '.join(self.devices)})"
            )
        dev = self.devices[segment]
        return dev.all() if trial is None else dev.trial(self.trial(trial))


def frame_ends(raw: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Offset one past the last byte of each frame starting at ``offsets`` in ``raw``."""
    offsets = np.asarray(offsets, dtype=np.int64)
    if offsets.size == 0:
        return offsets.copy()
    n = raw.size
    ln = raw[np.minimum(offsets + 3, n - 1)].astype(np.int64)
    ext = ln == 0xFF
    size = ln + 5
    if ext.any():
        o = offsets[ext]
        hi = raw[np.minimum(o + 4, n - 1)].astype(np.int64)
        lo = raw[np.minimum(o + 5, n - 1)].astype(np.int64)
        size[ext] = (hi << 8 | lo) + 7
    return offsets + size


def _empty_samples() -> Samples:
    z = np.zeros(0, dtype=np.int64)
    return Samples(BID_MASTER, z, z, z, z, z, z)


def _time_scale(meta: dict[str, Any], where: Path | str = "session.json") -> float:
    try:
        scale = float(meta.get("time_scale") or 1.0)
    except (TypeError, ValueError):
        scale = float("nan")
    if not (np.isfinite(scale) and scale > 0):
        raise UserError(
            f"{where}: time_scale {meta.get('time_scale')!r} is not a positive number "
            "(only simulated sessions have one; remove it for real devices)"
        )
    return scale


def _load_device(
    folder: Path,
    d: dict[str, Any],
    t0_ns: int,
    scale: float = 1.0,
    cache: dict[str, Decoded] | None = None,
) -> DeviceData:
    """One device of the session; receive times in session seconds (× ``scale``).

    A sensor behind a master (``"bus_id"`` in its entry) gets the frames of its bus id from
    the master's shared ``.mtb``, which ``cache`` (file name -> Decoded) decodes only once."""
    seg = d["segment"]
    if d.get("raw_format") == "xdf-imu":  # app.lsl.xdf_import: the XDF file is the raw data
        return _load_xdf_device(folder, d, read_session_json(folder))
    if "exports" in (d.get("files") or {}):
        return _load_imported(folder, d)
    warnings: list[str] = []
    mtb = folder / d["files"]["mtb"]
    times = folder / d["files"]["times"]
    try:
        raw_bytes = mtb.read_bytes()
    except FileNotFoundError:
        warnings.append(f"{mtb.name} is missing: no data of this device (the session is damaged)")
        raw_bytes = b""
    except OSError as exc:
        raise UserError(f"{mtb}: cannot read the raw data of device {seg} ({exc})") from None
    rec, w = receive_records(mtb.name, times, len(raw_bytes), d)
    warnings += w
    raw = np.frombuffer(raw_bytes, dtype=np.uint8)
    cache = {} if cache is None else cache
    decoded = cache.get(mtb.name)
    hid = d.get("raw_format") == "hid-reports"
    if decoded is None:  # a raw log is a file: MT Manager's long messages (a replay) are kept
        decoded = cache[mtb.name] = (
            _decode_hid(folder, d, raw_bytes) if hid else decode_bytes(raw, log_file=True)
        )
    bus_id = d.get("bus_id")
    if hid:
        samples = decoded.devices.get(BID_MASTER) or _empty_samples()
        if decoded.bad_bytes:
            warnings.append(f"{mtb.name}: {decoded.bad_bytes} bytes are no input report")
    elif bus_id is not None:
        samples = decoded.devices.get(int(bus_id))
        if samples is None:
            have = ", ".join(str(b) for b in decoded.devices) or "none"
            warnings.append(f"{mtb.name}: no frames of bus id {bus_id} (bus ids found: {have})")
            samples = _empty_samples()
    elif decoded.devices:
        samples = decoded.devices.get(BID_MASTER) or next(iter(decoded.devices.values()))
    else:
        samples = _empty_samples()
    data = samples.mid == MID.MTData2
    if len(samples) and not data.all():
        samples = samples.select(data | (samples.mid == MID.MTData))
    if hid:  # every row is a report of the anchor sensor, all of one size
        ends = samples.offset + int(decoded.info[0]["anchor_size"])
    else:
        ends = frame_ends(raw, samples.offset)
    reads = np.zeros(rec.size, dtype=[("t_s", "f8"), ("offset", "i8"), ("nbytes", "i8")])
    reads["t_s"] = (rec["t_host_ns"] - t0_ns) / 1e9
    if scale != 1.0:
        reads["t_s"] *= scale  # host seconds -> session seconds, as session.json's times
    reads["offset"] = rec["offset"]
    reads["nbytes"] = rec["nbytes"]
    receive_s = receive_seconds(reads["t_s"], rec["offset"] + rec["nbytes"], ends)
    return DeviceData(seg, d, decoded, samples, receive_s, ends, reads, warnings)


_NO_RECORDS = np.dtype([("t_host_ns", "<i8"), ("offset", "<i8"), ("nbytes", "<i8")])


def receive_records(
    mtb_name: str, times: Path, size: int, d: dict[str, Any]
) -> tuple[np.ndarray, list[str]]:
    """The ``.times`` records of a raw log of ``size`` bytes that lie within it, and the
    warnings of a damaged one (sidecar missing or unreadable, log truncated, bytes without a
    receive-time record). ``d``: the device's session.json entry (``header_bytes``)."""
    warnings: list[str] = []
    try:
        rec, _, w = read_times(times)
    except FileNotFoundError:
        warnings.append(f"{times.name} is missing: receive times unknown (the session is damaged)")
        rec, w = np.zeros(0, dtype=_NO_RECORDS), []
    except (OSError, ValueError) as exc:
        warnings.append(f"{times.name}: unreadable ({exc}); receive times unknown")
        rec, w = np.zeros(0, dtype=_NO_RECORDS), []
    warnings += w
    if rec.size and int(rec["offset"][-1] + rec["nbytes"][-1]) > size and size:
        expected = int(rec["offset"][-1] + rec["nbytes"][-1])
        keep = rec["offset"] + rec["nbytes"] <= size
        warnings.append(
            f"{mtb_name} is truncated: {size} of the {expected} bytes its receive-time records "
            f"describe ({int((~keep).sum())} reads beyond the end of the file)"
        )
        rec = rec[keep]
    covered = (
        int(rec["offset"][-1] + rec["nbytes"][-1]) if rec.size else int(d.get("header_bytes", 0))
    )
    if size > covered:
        warnings.append(f"{mtb_name}: the last {size - covered} bytes have no receive-time record")
    return rec, warnings


def receive_seconds(read_t_s: np.ndarray, read_end: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Receive time (session seconds) of frames ending at byte ``ends``: that of the first read
    whose end (``read_end``, increasing) reaches the frame's end; NaN after the last read."""
    out = np.full(ends.size, np.nan)
    if read_end.size and ends.size:
        i = np.searchsorted(read_end, ends, side="left")
        ok = i < read_end.size
        out[ok] = read_t_s[i[ok]]
    return out


def _load_xdf_device(folder: Path, d: dict[str, Any], meta: dict[str, Any]) -> DeviceData:
    """An imported XDF segment: one row per LSL sample, received at its time stamp."""
    from app.lsl.xdf_import import xdf_decoded, xdf_samples

    smp, t = xdf_samples(folder, meta, d)
    reads = np.zeros(t.size, dtype=[("t_s", "f8"), ("offset", "i8"), ("nbytes", "i8")])
    reads["t_s"], reads["offset"], reads["nbytes"] = t, np.arange(t.size), 1
    return DeviceData(d["segment"], d, xdf_decoded(smp), smp, t, smp.offset + 1, reads, [])


def _decode_hid(folder: Path, d: dict[str, Any], raw: bytes) -> Decoded:
    """A HID raw log decoded with its descriptor (``info[0]``: input report id -> size)."""
    from devices.hid.decode import SensorLayout, decode_reports
    from devices.hid.descriptor import HidDescriptorError, parse_descriptor

    path = folder / str(d.get("descriptor") or f"{d['segment']}.hid-descriptor")
    try:
        layout = SensorLayout.from_descriptor(parse_descriptor(path.read_bytes()))
    except OSError as exc:
        raise UserError(f"{path}: cannot read the HID report descriptor ({exc})") from None
    except HidDescriptorError as exc:
        raise UserError(f"{path}: {exc}") from None
    dec = decode_reports(layout, raw)
    dec.info.append({"anchor_size": layout.sizes[layout.anchor]})
    return dec


def _load_imported(folder: Path, d: dict[str, Any]) -> DeviceData:
    """A device imported from MT Manager text exports (``app.session.xsens_import``): its rows
    of every export in trial order; "receive" time = the session time of each row's sample
    clock (the export's first row at its ``first_row_s``). The unwrapped PacketCounter of each
    further export continues the previous one's, so gaps are those inside the exports."""
    from app.session.imported import export_times
    from devices.errors import XsensExportError
    from devices.xsens_export import read_export

    seg = d["segment"]
    rate = float((d.get("config") or {}).get("rate_hz") or 0) or 100.0
    parts: list[Samples] = []
    times: list[np.ndarray] = []
    next_counter = 0
    rows = 0
    for e in d.get("exports", []):
        path = folder / str(e["file"])
        try:
            exp = read_export(path)
        except XsensExportError as exc:
            raise UserError(f"device {seg}: {exc}") from None
        s = exp.samples
        if not len(s):
            continue
        s.offset = s.offset + rows
        rows += len(s)
        if (s.packet_counter >= 0).any():
            s.packet_counter = np.where(
                s.packet_counter >= 0, s.packet_counter - s.packet_counter[0] + next_counter, -1
            )
            next_counter = int(s.packet_counter.max()) + 1
        parts.append(s)
        times.append(float(e["first_row_s"]) + export_times(exp, str(e["clock"]), rate))
    samples = Samples.concat(parts) if parts else _empty_samples()
    receive_s = np.concatenate(times) if times else np.zeros(0)
    decoded = Decoded(
        devices={BID_MASTER: samples} if len(samples) else {},
        message_counts={int(MID.MTData2): len(samples)} if len(samples) else {},
    )
    reads = np.zeros(0, dtype=[("t_s", "f8"), ("offset", "i8"), ("nbytes", "i8")])
    ends = np.zeros(len(samples), dtype=np.int64)
    return DeviceData(seg, d, decoded, samples, receive_s, ends, reads, [])


def session_trials(meta: dict[str, Any]) -> list[TrialInfo]:
    """The trials of a ``session.json`` (in its order)."""
    return [
        TrialInfo(
            str(t["name"]),
            float(t["start_s"]),
            None if t.get("end_s") is None else float(t["end_s"]),
            None if t.get("task") is None else str(t["task"]),
        )
        for t in meta.get("trials", [])
    ]


def load_session(path: str | Path) -> Session:
    """Open a session folder and decode every device (raises ``UserError`` for a folder that
    is not a session; damage inside a session gives ``warnings``). All its times are session
    seconds (see the module docstring)."""
    path = session_folder(path)
    meta = read_session_json(path)
    t0 = int(meta.get("t0_mono_ns", 0))
    scale = _time_scale(meta, path / "session.json")
    trials = session_trials(meta)
    warnings: list[str] = []
    if not meta.get("complete"):
        why = meta.get("end_reason") or "session.json records no end"
        warnings.append(f"{path.name}: the recording did not end cleanly ({why})")
    devices: dict[str, DeviceData] = {}
    session = Session(path, meta, trials, devices, warnings)
    cache: dict[str, Decoded] = {}  # a master's .mtb is decoded once for all its sensors
    for d in meta.get("devices", []):
        dev = _load_device(path, d, t0, scale, cache)
        dev._session = session
        devices[dev.segment] = dev
        warnings += [f"{dev.segment}: {w}" for w in dev.warnings]
    return session
