"""Writing a session folder: ``session.json`` (atomic, on every change) and one raw log per device.

Layout (see docs/formats/session-folder.md)::

    <folder>/session.json          metadata, rewritten atomically (temp file, fsync, rename)
    <folder>/<segment>.mtb         raw bytes as received (Configuration message first)
    <folder>/<segment>.times       receive time and byte offset of every read (app.recording.rawlog)
    <folder>/master-N.mtb/.times   sensors behind one master: one raw log shared by their
                                   segments, each entry naming its bus id (``add_master``)
    <folder>/<segment>.hid         a HID sensor's input reports as received, concatenated
                                   (``"raw_format": "hid-reports"``; ``files.mtb`` names it)
    <folder>/<segment>.hid-descriptor  its report descriptor as read from the device

Times in ``session.json`` are seconds from the session's start (``t0_mono_ns``, host
``time.monotonic_ns()``); ``started_utc`` is the wall clock at that moment. Both come from the
writer's ``clock`` (``app.recording.clock``: the machine's by default, a virtual one in tests).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import re
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from app.atomic import write_atomic, write_json_atomic
from app.errors import UserError
from app.recording.clock import SYSTEM_CLOCK, Clock
from app.recording.rawlog import RawLog

__all__ = [
    "SESSION_FORMAT",
    "SessionWriter",
    "check_subject_code",
    "make_session_folder",
]

SESSION_FORMAT = "armtrack-session/1"


def _utc(ns: int) -> str:
    return _dt.datetime.fromtimestamp(ns / 1e9, _dt.UTC).isoformat(timespec="milliseconds")


@contextlib.contextmanager
def session_write_errors(out_root: Path) -> Iterator[None]:
    """Turn a failure to create a session folder or its files into one ``UserError`` line.

    ``ValueError`` (a bad subject code, ...) keeps its message; ``OSError`` (no permission, full
    disk) says which folder and what to do.
    """
    try:
        yield
    except ValueError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(
            f"cannot write the session folder under {out_root}: {exc.strerror or exc}; "
            "choose a writable folder with --out"
        ) from None


def check_subject_code(subject: str) -> str:
    """``subject`` when it is a plain code (letters, digits, ``_ - .``, not starting with ``.``
    or ``-``, at most 64 characters); ValueError otherwise: a path (``../x``) or a name with
    spaces must never become part of a folder name."""
    if not isinstance(subject, str) or not _SUBJECT_RE.match(subject):
        raise ValueError(
            f"subject code {subject!r}: use letters, digits, '_', '-' or '.' (a code, no names)"
        )
    return subject


def make_session_folder(root: Path, subject: str) -> Path:
    """Create ``<root>/<subject>_<UTC date-time>`` (with a suffix if it exists) and return it.
    The subject code is checked first (ValueError): nothing is created for a bad one."""
    check_subject_code(subject)
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
    base = f"{subject}_{stamp}"
    for i in range(1000):
        folder = root / (base if i == 0 else f"{base}-{i}")
        try:
            folder.mkdir()
            return folder
        except FileExistsError:
            continue
    raise FileExistsError(f"{root}: cannot create a new session folder")


_SUBJECT_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class SessionWriter:
    """The session being recorded. Every mutating call rewrites ``session.json`` atomically."""

    def __init__(
        self,
        folder: Path,
        *,
        subject: str,
        side: str,
        software_version: str,
        time_scale: float = 1.0,
        task: str | None = None,
        clock: Clock = SYSTEM_CLOCK,
    ):
        """``time_scale``: only for simulated devices running faster than real time
        (``SimSettings.time_scale``): session seconds per host second; stored in session.json
        (``"time_scale"``, left out when 1) and applied to every ``*_s`` time written.
        ``task``: what the subject does in this session (e.g. "eating"), ``"task"`` in
        session.json (None when not given). ``clock``: the host clocks of the session (the
        devices' receive times must be on the same monotonic clock)."""
        check_subject_code(subject)
        if side not in ("left", "right"):
            raise ValueError(f"side {side!r}: use 'left' or 'right'")
        if not 0 < time_scale <= 100:
            raise ValueError(f"time_scale {time_scale}: use a factor in (0, 100]")
        self.folder = Path(folder)
        self.time_scale = float(time_scale)
        self.clock = clock
        self.t0_mono_ns = clock.monotonic_ns()
        self.t0_wall_ns = clock.time_ns()
        self.logs: dict[str, RawLog] = {}
        #: called with (text, t_s) for every trial start and end and device event (e.g. the LSL
        #: marker stream of ``armtrack record --lsl``); must not block
        self.listeners: list[Callable[[str, float], None]] = []
        self._lock = threading.RLock()  # the recorder's reconnect threads add events too
        self.meta: dict[str, Any] = {
            "format": SESSION_FORMAT,
            "software_version": software_version,
            "subject": subject,
            "side": side,
            "task": task,
            "started_utc": _utc(self.t0_wall_ns),
            "t0_wall_ns": self.t0_wall_ns,
            "t0_mono_ns": self.t0_mono_ns,
            "ended_utc": None,
            "complete": False,
            "end_reason": None,
            "trials": [],
            "devices": [],
            "sync": None,  # filled by the time synchronisation (devices.timesync) when computed
        }
        if self.time_scale != 1.0:
            self.meta["time_scale"] = self.time_scale
        self.save()

    def t_s(self, t_mono_ns: int | None = None) -> float:
        """Seconds since the session start for a host monotonic time (now by default), times
        ``time_scale``."""
        t = self.clock.monotonic_ns() if t_mono_ns is None else t_mono_ns
        return round((t - self.t0_mono_ns) / 1e9 * self.time_scale, 6)

    def save(self) -> None:
        with self._lock:
            write_json_atomic(self.folder / "session.json", self.meta)

    def device(self, segment: str) -> dict[str, Any]:
        for d in self.meta["devices"]:
            if d["segment"] == segment:
                return d
        raise KeyError(segment)

    def add_opened_device(self, segment: str, dev: Any, **extra: Any) -> RawLog:
        """Register an opened ``devices.base.Device`` (its plugin, address, identity, applied
        configuration and Configuration header); ``extra`` goes into its session.json entry
        next to the device's name."""
        config = getattr(dev, "config", None)
        raw_format = getattr(dev, "raw_format", None)
        if raw_format == "hid-reports":  # devices.plugins.hid_sensor: the descriptor beside
            desc = f"{segment}.hid-descriptor"
            write_atomic(self.folder / desc, lambda fh: fh.write(dev.descriptor))
            extra = {
                "raw_format": raw_format,
                "descriptor": desc,
                "sensors": list(getattr(dev, "sensors", [])),
                **extra,
            }
        return self.add_device(
            segment,
            plugin=dev.plugin_name,
            address=dev.address,
            identity=dev.identity.as_dict(),
            config=config.as_dict() if config else {},
            header=dev.header,
            extra={"name": dev.name, **extra},
            suffix=".hid" if raw_format == "hid-reports" else ".mtb",
        )

    def add_device(
        self,
        segment: str,
        *,
        plugin: str,
        address: str,
        identity: dict[str, str],
        config: dict[str, Any],
        header: bytes,
        extra: dict[str, Any] | None = None,
        suffix: str = ".mtb",
    ) -> RawLog:
        """Register a device and open its raw log (``header`` = its Configuration message;
        ``suffix`` of the raw log: ``.mtb`` for Xbus bytes, ``.hid`` for HID reports)."""
        if any(d["segment"] == segment for d in self.meta["devices"]):
            raise ValueError(f"segment {segment!r} has two devices")
        log = RawLog(
            self.folder / f"{segment}{suffix}",
            self.folder / f"{segment}.times",
            header,
            self.t0_mono_ns,
            self.t0_wall_ns,
        )
        self.logs[segment] = log
        entry = {
            "segment": segment,
            "id": identity.get("device_id"),
            "identity": identity,
            "config": config,
            "plugin": plugin,
            "address": address,
            "files": {"mtb": log.mtb_path.name, "times": log.times_path.name},
            "header_bytes": len(header),
            "events": [],
        }
        if extra:
            entry.update(extra)
        self.meta["devices"].append(entry)
        self.save()
        return log

    def add_master(self, log_name: str, dev: Any, segments: dict[str, int], **extra: Any) -> RawLog:
        """Register an opened bus master (``devices.plugins.xbus_master.XbusMasterDevice``)
        whose sensors are the segments ``segments`` (segment -> bus id, 1..N): its bytes go
        once, as received, into ``<log_name>.mtb``/``.times`` and every segment gets its own
        session.json entry naming that file, its ``"bus_id"``, ``"log"`` (= ``log_name``) and
        ``"master"`` (the master's id, product code, firmware and sensors). ValueError for a
        bus id that is not on the master, two segments on one bus id or a segment given twice.
        """
        sensors = {s.bus_id: s for s in getattr(dev, "sensors", [])}
        used: dict[int, str] = {}
        for seg, bid in segments.items():
            if bid not in sensors:
                have = ", ".join(str(b) for b in sensors) or "none"
                raise ValueError(
                    f"segment {seg}: bus id {bid} is not on the master at {dev.address} "
                    f"(its sensors have bus ids {have})"
                )
            if bid in used:
                raise ValueError(f"segments {used[bid]} and {seg} are both on bus id {bid}")
            if any(d["segment"] == seg for d in self.meta["devices"]):
                raise ValueError(f"segment {seg!r} has two devices")
            used[bid] = seg
        log = RawLog(
            self.folder / f"{log_name}.mtb",
            self.folder / f"{log_name}.times",
            dev.header,
            self.t0_mono_ns,
            self.t0_wall_ns,
        )
        self.logs[log_name] = log
        ident = dev.identity.as_dict()
        config = getattr(dev, "config", None)
        master = {
            "log": log_name,
            "id": ident["device_id"],
            "product_code": ident["product_code"],
            "firmware": ident["firmware"],
            "sensors": {str(b): s.device_id for b, s in sensors.items()},
        }
        for seg, bid in segments.items():
            sid = sensors[bid].device_id
            self.meta["devices"].append(
                {
                    "segment": seg,
                    "id": sid,
                    "identity": {**ident, "device_id": sid},
                    "config": config.as_dict() if config else {},
                    "plugin": dev.plugin_name,
                    "address": dev.address,
                    "files": {"mtb": log.mtb_path.name, "times": log.times_path.name},
                    "header_bytes": len(dev.header),
                    "events": [],
                    "bus_id": bid,
                    "log": log_name,
                    "master": master,
                    "name": dev.name,
                    **extra,
                }
            )
        self.save()
        return log

    def _entries(self, name: str) -> list[dict[str, Any]]:
        """The session.json entries of a segment, or of every segment of a master's log."""
        found = [d for d in self.meta["devices"] if d.get("log", d["segment"]) == name]
        return found or [self.device(name)]

    def add_event(self, segment: str, kind: str, **info: Any) -> None:
        """Record a device event (``disconnect``, ``reconnect``, ``silent``...) now; for a
        master's log name, on each of its segments."""
        with self._lock:
            t_s = self.t_s()
            entries = self._entries(segment)
            for d in entries:
                d["events"].append({"type": kind, "t_s": t_s, **info})
            self.save()
        for d in entries:  # listeners hear it per segment (a master's: each of its sensors')
            self._tell(f"device {d['segment']} {kind}", t_s)

    def _tell(self, text: str, t_s: float) -> None:
        for fn in self.listeners:
            try:
                fn(text, t_s)
            except Exception:  # a listener (LSL) must never stop the recording
                pass

    def start_trial(self, name: str, *, task: str | None = None) -> None:
        """Start trial ``name`` now (ending an open one); ``task``: the task it belongs to,
        stored on the trial as ``"task"`` (left out when None)."""
        if self.meta["trials"] and self.meta["trials"][-1]["end_s"] is None:
            self.end_trial()
        trial: dict[str, Any] = {"name": name, "start_s": self.t_s(), "end_s": None}
        if task is not None:
            trial["task"] = task
        self.meta["trials"].append(trial)
        self.save()
        self._tell(f"trial {name} start", trial["start_s"])

    def end_trial(self) -> None:
        if self.meta["trials"] and self.meta["trials"][-1]["end_s"] is None:
            trial = self.meta["trials"][-1]
            trial["end_s"] = self.t_s()
            self.save()
            self._tell(f"trial {trial['name']} end", trial["end_s"])

    def sync(self) -> None:
        """fsync every raw log (call at least once a second)."""
        for log in self.logs.values():
            log.sync()

    def finish(self, *, clean: bool, reason: str) -> None:
        """Close the logs and mark the session ended (``complete`` only when ``clean``)."""
        errors = []
        for log in self.logs.values():
            try:
                log.close()
            except OSError as exc:
                errors.append(str(exc))
        if self.meta["trials"] and self.meta["trials"][-1]["end_s"] is None:
            trial = self.meta["trials"][-1]
            trial["end_s"] = self.t_s()
            self._tell(f"trial {trial['name']} end", trial["end_s"])
        self.meta["ended_utc"] = _utc(self.clock.time_ns())
        self.meta["complete"] = bool(clean and not errors)
        self.meta["end_reason"] = reason
        for d in self.meta["devices"]:
            log = self.logs.get(d.get("log", d["segment"]))
            if log is not None:
                d["bytes"] = log.size
                d["reads"] = log.reads
        self.save()
