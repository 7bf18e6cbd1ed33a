"""XDF import: a LabRecorder recording with armtrack's LSL streams becomes a session folder.

``import_xdf(path, out_root, subject=..., side=...)`` reads the file with pyxdf (clock offsets
applied, time stamps as sent: no dejittering) and finds armtrack's streams: type ``IMU`` named
``armtrack <segment>`` (9 channels acc, gyr, mag as ``armtrack record --lsl`` publishes them)
and ``armtrack markers`` (trial and calibration-step starts and ends). It writes a new session
folder whose raw data is the XDF file itself, copied verbatim (``recording.xdf``), and whose
``session.json`` says for each segment ``"raw_format": "xdf-imu"`` and which stream to read
(``"xdf_stream"``: name and source id). Trials come from the markers: ``trial NAME start`` /
``trial NAME end``, and the guided calibration's ``calibration STEP go`` / ``... accepted``
(kind ``calibration``). Session seconds are seconds from the first sample of any armtrack IMU
stream on the LSL clock of the recording host.

``load_session`` then decodes the XDF (``xdf_samples``) into the same ``Samples`` every plugin
delivers: device time = receive time = the LSL time stamp (the publisher already put each sample
on the recording host's clock through its clock model), so processing and review work as for a
recorded session. Other streams of the file stay in the copy, untouched.
"""

from __future__ import annotations

import datetime as _dt
import logging
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import UserError
from app.lsl import require_pyxdf
from devices.counters import SAMPLE_TIME_FINE_HZ
from devices.xbus.constants import MID
from devices.xbus.samples import Decoded, Samples

__all__ = ["XDF_FILENAME", "import_xdf", "read_xdf", "xdf_samples"]

XDF_FILENAME = "recording.xdf"
IMU_PREFIX = "armtrack "


def _first(d: dict, key: str, default: Any = None) -> Any:
    v = d.get(key)
    if isinstance(v, list):
        return v[0] if v else default
    return default if v is None else v


class _Collect(logging.Handler):
    """pyxdf's error messages (corruption it skipped over) while one file loads."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if record.levelno >= logging.ERROR or "zero-length chunk" in text:
            self.messages.append(text)


def read_xdf(path: Path, problems: list[str] | None = None) -> tuple[list[dict], dict]:
    """pyxdf.load_xdf with armtrack's settings; UserError (one line) for a file it cannot read.
    ``problems`` gets what pyxdf skipped over (corrupt chunks) in a file it could read."""
    pyxdf = require_pyxdf()
    log = logging.getLogger("pyxdf")
    collect = _Collect()
    log.addHandler(collect)
    try:
        return pyxdf.load_xdf(str(path), synchronize_clocks=True, dejitter_timestamps=False)
    except Exception as exc:  # any error of the parser on a bad file (struct, XML, values...)
        why = str(exc).splitlines()[0] if str(exc) else "no detail"
        raise UserError(f"{path}: not a readable XDF file ({type(exc).__name__}: {why})") from None
    finally:
        log.removeHandler(collect)
        if problems is not None:
            problems.extend(collect.messages)


def _imu_streams(streams: list[dict], path: Path) -> dict[str, dict]:
    """armtrack's IMU streams by segment; UserError for one that is not as armtrack publishes
    it (9 numeric channels) or a segment given twice."""
    out = {}
    for s in streams:
        info = s["info"]
        name = str(_first(info, "name", ""))
        if _first(info, "type") == "IMU" and name.startswith(IMU_PREFIX):
            n, fmt = _first(info, "channel_count"), _first(info, "channel_format")
            x = np.asarray(s.get("time_series"))
            if (
                str(n) != "9"
                or fmt not in ("float32", "double64")
                or x.ndim != 2
                or x.shape[1] != 9
            ):
                raise UserError(
                    f"{path}: XDF stream {name!r} is not an armtrack IMU stream "
                    f"({n} {fmt} channels; armtrack publishes 9 float32)"
                )
            seg = name[len(IMU_PREFIX) :]
            if seg in out:
                raise UserError(f"{path}: two XDF streams named {name!r}; keep one per segment")
            out[seg] = s
    return out


def _marker_streams(streams: list[dict]) -> list[dict]:
    return [s for s in streams if _first(s["info"], "name") == "armtrack markers"]


def _markers(streams: list[dict]) -> list[tuple[float, str]]:
    for s in _marker_streams(streams):
        return [
            (float(t), str(v[0]) if len(v) else "")
            for t, v in zip(s["time_stamps"], s["time_series"], strict=False)
        ]
    return []


def _trials(markers: list[tuple[float, str]], t0: float) -> list[dict[str, Any]]:
    """The session's trials from the markers (sorted by time stamp): ``trial NAME start/end``,
    and the calibration steps: ``calibration STEP start/end`` (each accepted step as the
    recording session stored it; ``withdrawn`` marks the step accepted before as superseded),
    or, in files written before those markers, ``calibration STEP go/accepted``."""
    exact = any(t.split()[0:1] == ["calibration"] and t.endswith(" start") for _, t in markers)
    calib = {"start": "start", "end": "end"} if exact else {"go": "start", "accepted": "end"}
    trials: list[dict[str, Any]] = []
    open_: dict[str, dict[str, Any]] = {}
    done: dict[str, dict[str, Any]] = {}
    for t, text in sorted(markers):
        parts = text.split()
        if len(parts) == 3 and parts[0] == "trial":
            name, what = parts[1], parts[2]
            kind = "calibration" if name.startswith("calib_") else None
        elif len(parts) == 3 and parts[0] == "calibration":
            if parts[2] == "withdrawn" and parts[1] in done:
                done[parts[1]]["superseded"] = True
                continue
            name, what = parts[1], calib.get(parts[2], "")
            kind = "calibration"
        else:
            continue
        if what == "start":
            trial = {"name": name, "start_s": round(t - t0, 6), "end_s": None}
            if kind:
                trial["kind"] = kind
            trials.append(trial)
            open_[name] = trial
        elif what == "end" and name in open_:
            open_[name]["end_s"] = round(t - t0, 6)
            done[name] = open_.pop(name)
    return trials


def _warn(text: str) -> None:
    print(f"armtrack: warning: {text}", file=sys.stderr, flush=True)


def import_xdf(
    path: Path,
    out_root: Path,
    *,
    subject: str | None,
    side: str,
    warn: Callable[[str], None] = _warn,
) -> Path:
    """Make a session folder under ``out_root`` from the XDF file ``path``; returns it.

    A file LabRecorder did not close (an armtrack stream without its StreamFooter: the
    recording was cut) or with corrupt chunks pyxdf skipped is imported with what it holds,
    said in one ``warn`` line each, and the session is marked incomplete (``"complete":
    false``, ``"import_warnings"`` in session.json)."""
    from app import __version__
    from app.recording.session_writer import make_session_folder, write_json_atomic

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such XDF file")
    problems: list[str] = []
    streams, header = read_xdf(path, problems)
    imus = _imu_streams(streams, path)
    if not imus:
        names = ", ".join(str(_first(s["info"], "name")) for s in streams) or "none"
        raise UserError(
            f"{path}: no armtrack IMU streams (type IMU, named 'armtrack <segment>'; "
            f"streams in the file: {names})"
        )
    missing = [seg for seg in ("upper", "forearm") if seg not in imus]
    if missing:
        raise UserError(f"{path}: no armtrack stream for {', '.join(missing)}")
    unclosed = [
        str(_first(s["info"], "name"))
        for s in [*imus.values(), *_marker_streams(streams)]
        if not s.get("footer")
    ]
    empty = [seg for seg, s in imus.items() if not len(s["time_stamps"])]
    if empty:
        cut = " (the file ends before LabRecorder closed it)" if unclosed else ""
        raise UserError(f"{path}: the armtrack stream of {', '.join(empty)} holds no samples{cut}")
    t0 = min(float(s["time_stamps"][0]) for s in imus.values())
    notes = []  # one line: what is wrong with the file, and what pyxdf skipped over
    if unclosed:
        notes.append(
            f"{path.name} ends before LabRecorder closed {', '.join(unclosed)} (no StreamFooter:"
            " the recording was cut or the file truncated); imported what it holds"
        )
    if problems:
        where = "place" if len(problems) == 1 else "places"
        damage = f"pyxdf skipped over {len(problems)} damaged {where} ({problems[0]})"
        notes = [f"{notes[0]}; {damage}"] if notes else [f"{path.name}: {damage}"]
    for note in notes:
        warn(note)
    if subject is None:
        acq = _first(_first(imus["upper"]["info"], "desc", {}) or {}, "acquisition", {}) or {}
        subject = str(_first(acq, "subject", "") or "XDF01")
    folder = make_session_folder(Path(out_root), subject)
    try:
        shutil.copyfile(path, folder / XDF_FILENAME)
        devices = []
        for seg, s in imus.items():
            info = s["info"]
            acq = _first(_first(info, "desc", {}) or {}, "acquisition", {}) or {}
            dev_id = str(_first(acq, "device_id", "") or seg)
            rate = float(_first(info, "nominal_srate", 0) or 0)
            devices.append(
                {
                    "segment": seg,
                    "id": dev_id,
                    "identity": {"device_id": dev_id, "product_code": "LSL IMU", "firmware": ""},
                    "config": {"rate_hz": round(rate) if rate else None},
                    "plugin": "xdf",
                    "address": f"{path.name}#{_first(info, 'name')}",
                    "raw_format": "xdf-imu",
                    "xdf_stream": {
                        "name": _first(info, "name"),
                        "source_id": _first(info, "source_id"),
                    },
                    "files": {"mtb": XDF_FILENAME, "times": XDF_FILENAME},
                    "header_bytes": 0,
                    "events": [],
                }
            )
        now = _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")
        meta = {
            "format": "armtrack-session/1",
            "software_version": __version__,
            "subject": subject,
            "side": side,
            "task": None,
            "started_utc": str(_first(header.get("info", {}), "datetime", now)),
            "t0_wall_ns": 0,
            "t0_mono_ns": 0,
            "xdf_t0_s": t0,
            "ended_utc": now,
            "complete": not notes,
            "end_reason": f"imported from {path.name}" + ("" if not notes else " (damaged)"),
            "trials": _trials(_markers(streams), t0),
            "devices": devices,
            "sync": None,
        }
        if notes:
            meta["import_warnings"] = notes
        write_json_atomic(folder / "session.json", meta)
    except OSError as exc:
        shutil.rmtree(folder, ignore_errors=True)
        why = exc.strerror or exc
        raise UserError(f"cannot write the session under {out_root}: {why}") from None
    return folder


def xdf_samples(
    folder: Path, meta: dict[str, Any], entry: dict[str, Any]
) -> tuple[Samples, np.ndarray]:
    """One imported segment: (Samples, receive time in session seconds)."""
    streams, _ = read_xdf(Path(folder) / entry["files"]["mtb"])
    want = entry.get("xdf_stream") or {}
    for s in streams:
        info = s["info"]
        if _first(info, "name") == want.get("name") and _first(info, "source_id") == want.get(
            "source_id"
        ):
            break
    else:
        raise UserError(f"{folder / XDF_FILENAME}: no stream {want.get('name')!r} in the file")
    t = np.asarray(s["time_stamps"], dtype=np.float64) - float(meta.get("xdf_t0_s", 0.0))
    x = np.asarray(s["time_series"], dtype=np.float64).reshape(-1, 9)
    n = t.size
    ticks = np.round(t * SAMPLE_TIME_FINE_HZ).astype(np.int64)
    none = np.full(n, -1, dtype=np.int64)
    smp = Samples(
        0xFF,
        np.arange(n, dtype=np.int64),
        np.full(n, int(MID.MTData2), dtype=np.int64),
        none,
        none.copy(),
        ticks % (1 << 32),
        ticks,
        {"acc": x[:, 0:3], "gyr": x[:, 3:6], "mag": x[:, 6:9]},
    )
    return smp, t


def xdf_decoded(smp: Samples) -> Decoded:
    return Decoded(devices={0xFF: smp}, n_bytes=len(smp))
