"""``armtrack record --lsl-in NAME_OR_TYPE``: foreign LSL streams recorded into the session.

Each stream whose name or type matches is resolved at start (``RESOLVE_S``), opened with
``recover=True`` (an outlet that restarts is picked up again) and pulled by its own thread.
Its samples are written as they come into ``lsl-<name>.lsl`` beside the IMU logs, with the
session's append-only raw-log writer (``app.recording.rawlog.RawLog``: every pull is one append, its
receive time in ``lsl-<name>.times``; fsynced with the other logs):

- header: one JSON line (``"format": "armtrack-lsl/1"``, the stream's name, type, source id,
  channel count, nominal rate, channel format, channel labels and units from its ``desc()``,
  and ``lsl_minus_monotonic_s``: ``pylsl.local_clock() − time.monotonic()`` at start);
- numeric streams: one little-endian float64 record per sample: the sample's LSL time stamp
  as sent (the sender's clock), the inlet's ``time_correction()`` at that pull (add it to get
  this host's LSL clock), then the channel values;
- string streams (markers): one JSON line per sample ``[timestamp, time_correction, values]``.

``read_lsl_streams(folder, meta)`` (``app.lsl.streams``) puts them on the session clock.
"""

from __future__ import annotations

import contextlib
import json
import re
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.errors import UserError
from app.lsl import lsl_minus_monotonic, require_pylsl
from app.recording.rawlog import RawLog

__all__ = ["LSL_FORMAT", "RESOLVE_S", "LslInletRecorder", "stream_labels"]

LSL_FORMAT = "armtrack-lsl/1"
RESOLVE_S = 3.0
PULL_TIMEOUT_S = 0.2


def stream_labels(info: Any) -> tuple[list[str], list[str]]:
    """Channel labels and units from a StreamInfo's ``desc()/channels`` (ch1.. when absent)."""
    labels, units = [], []
    ch = info.desc().child("channels").child("channel")
    while not ch.empty():
        labels.append(ch.child_value("label"))
        units.append(ch.child_value("unit"))
        ch = ch.next_sibling()
    n = info.channel_count()
    if len(labels) != n:
        labels, units = [f"ch{i + 1}" for i in range(n)], [""] * n
    return labels, units


def _slug(name: str, taken: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "stream"
    slug, i = base, 1
    while slug in taken:
        i += 1
        slug = f"{base}-{i}"
    return slug


@dataclass
class _Inlet:
    name: str
    slug: str
    inlet: Any
    log: RawLog
    numeric: bool
    channels: int
    samples: int = 0
    errors: int = 0
    last_error: str = ""
    thread: threading.Thread | None = None
    tc: float = 0.0
    meta: dict = field(default_factory=dict)


class LslInletRecorder:
    """Resolve, open and record the LSL streams matching ``queries`` into ``writer``'s session."""

    def __init__(
        self, writer: Any | None, queries: list[str], *, resolve_s: float = RESOLVE_S
    ) -> None:
        """``writer``: the session's ``SessionWriter``; it may be set later (``resolve`` before
        the session folder exists, so that a query matching nothing creates nothing)."""
        self.lsl = require_pylsl()
        self.writer = writer
        self.queries = list(queries)
        self.resolve_s = float(resolve_s)
        self.inlets: list[_Inlet] = []
        self._found: dict[str, Any] | None = None
        self._stop = threading.Event()

    def resolve(self) -> None:
        """Find the streams of every query (at most ``resolve_s`` each); UserError naming a
        query that matches nothing."""
        found: dict[str, Any] = {}
        for q in self.queries:
            if "'" in q:
                raise UserError(f"--lsl-in {q!r}: a name or type without quotes")
            infos = self.lsl.resolve_bypred(f"name='{q}' or type='{q}'", 1, self.resolve_s)
            if not infos:
                raise UserError(
                    f"--lsl-in {q}: no LSL stream with that name or type answered within "
                    f"{self.resolve_s:g} s (is its outlet running on this network?)"
                )
            for info in infos:
                found.setdefault(info.uid(), info)
        self._found = found

    def start(self) -> None:
        """Resolve every query unless ``resolve`` did (UserError naming one that matches
        nothing), open the streams, add them to the session and start pulling."""
        lsl = self.lsl
        if self._found is None:
            self.resolve()
        found = self._found or {}
        offset = lsl_minus_monotonic(lsl.local_clock)
        taken = {p.stem for p in self.writer.folder.iterdir()}
        entries = self.writer.meta.setdefault("lsl_streams", [])
        for info in found.values():
            inlet = lsl.StreamInlet(info, max_buflen=360, recover=True)
            full = inlet.info(timeout=self.resolve_s)
            labels, units = stream_labels(full)
            numeric = full.channel_format() != lsl.cf_string
            slug = _slug(f"lsl-{full.name()}", taken)
            taken.add(slug)
            header = {
                "format": LSL_FORMAT,
                "name": full.name(),
                "type": full.type(),
                "source_id": full.source_id(),
                "hostname": full.hostname(),
                "channel_count": full.channel_count(),
                "nominal_srate": full.nominal_srate(),
                "channel_format": "string" if not numeric else "float64",
                "labels": labels,
                "units": units,
                "lsl_minus_monotonic_s": offset,
            }
            head = (json.dumps(header) + "\n").encode()
            folder = self.writer.folder
            log = RawLog(
                folder / f"{slug}.lsl",
                folder / f"{slug}.times",
                head,
                self.writer.t0_mono_ns,
                self.writer.t0_wall_ns,
            )
            self.writer.logs[slug] = log
            entry = {
                **{k: header[k] for k in ("name", "type", "source_id", "channel_count")},
                "nominal_srate": header["nominal_srate"],
                "labels": labels,
                "units": units,
                "files": {"lsl": log.mtb_path.name, "times": log.times_path.name},
                "header_bytes": len(head),
            }
            entries.append(entry)
            with contextlib.suppress(Exception):
                inlet.open_stream(timeout=self.resolve_s)
            self.inlets.append(
                _Inlet(full.name(), slug, inlet, log, numeric, full.channel_count(), meta=entry)
            )
        self.writer.save()
        for it in self.inlets:
            it.thread = threading.Thread(target=self._pull, args=(it,), daemon=True)
            it.thread.start()

    def _pull(self, it: _Inlet) -> None:
        while not self._stop.is_set():
            try:
                values, stamps = it.inlet.pull_chunk(timeout=PULL_TIMEOUT_S, max_samples=4096)
                if not stamps:
                    continue
                with contextlib.suppress(Exception):  # keeps the last estimate meanwhile
                    it.tc = float(it.inlet.time_correction(timeout=0.0))
                t_ns = time.monotonic_ns()
                n = len(stamps)
                if it.numeric:
                    rec = np.empty((n, 2 + it.channels), dtype="<f8")
                    rec[:, 0] = stamps
                    rec[:, 1] = it.tc
                    rec[:, 2:] = np.asarray(values, dtype=np.float64).reshape(n, it.channels)
                    data = rec.tobytes()
                else:
                    data = "".join(
                        json.dumps([t, it.tc, list(v)]) + "\n"
                        for t, v in zip(stamps, values, strict=True)
                    ).encode()
                it.log.append([(data, t_ns)])
                it.samples += n
            except Exception as exc:  # a vanished outlet, a full disk: count and go on
                it.errors += 1
                it.last_error = f"{type(exc).__name__}: {exc}"
                self._stop.wait(0.2)

    def close(self) -> None:
        """Stop pulling (the logs are closed with the session)."""
        self._stop.set()
        for it in self.inlets:
            if it.thread is not None:
                it.thread.join(timeout=2)
            it.meta["samples"] = it.samples
            with contextlib.suppress(Exception):
                it.inlet.close_stream()
        if self.writer is not None and self.inlets:
            with contextlib.suppress(OSError):
                self.writer.save()

    def summary(self) -> str:
        parts = [
            f"{it.name} {it.samples} samples" + (f" ({it.errors} errors)" if it.errors else "")
            for it in self.inlets
        ]
        return "lsl-in: " + ("; ".join(parts) or "no streams")
