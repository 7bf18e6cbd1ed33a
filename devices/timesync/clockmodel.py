"""Clock model of one device: device time (s) -> host time (s), per segment.

A segment is a stretch of a device's stream with one continuous device clock. A new segment
starts at a clock reset (device time steps back by more than ``reset_step_s``, or forward by more
than the elapsed host time plus ``max_latency_s``) or after a long gap (more than ``long_gap_s``
of device time without a frame). Within a segment

    host(d) = host_t0 + skew · (d − device_t0)

a line under every point (device time, host receive time): in the whole-recording form the
maximum-likelihood fit of ``latencyfit`` (with its fall-back, the least-squares fit to the lower
hull of ``envelope``), in the causal form the hull fit (see ``envelope``). ``skew`` is
host seconds per device second; the device's drift relative to the host clock is
``drift_ppm = (1/skew − 1)·1e6`` (positive: the device clock runs fast).

Two forms: :func:`fit_clock` uses the whole recording (for processing), :class:`CausalClock`
is updated batch by batch with what has arrived so far (for the live view), and
:func:`causal_host_times` replays a recording through it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from devices.timesync.envelope import Line, bin_minima, fit_lower_envelope, lower_hull

__all__ = [
    "CausalClock",
    "ClockModel",
    "ClockSegment",
    "causal_host_times",
    "find_segments",
    "fit_clock",
]


@dataclass(frozen=True)
class ClockSegment:
    """One segment's model: host(d) = host_t0 + skew·(d − device_t0); times in s.

    ``jitter_s``: standard deviation of the receive latency above the envelope;
    ``latency_p99_s``: its 99th percentile; ``uncertainty_s``: estimated RMS error of the model
    (spread of fits on two interleaved halves of the data, and how far the floor of the latency
    departs from a straight line); ``fit``: how the slope was found (``Line.fit``: "ml" for
    the default maximum-likelihood fit, "lsq" where it fell back to the hull, "prior" for a
    segment too short to tell its own drift).
    """

    index: int
    device_t0: float
    host_t0: float
    skew: float
    frames: int
    device_span_s: float
    host_start_s: float
    host_end_s: float
    jitter_s: float = 0.0
    latency_p99_s: float = 0.0
    uncertainty_s: float = 0.0
    fit: str = "lsq"

    @property
    def drift_ppm(self) -> float:
        return (1.0 / self.skew - 1.0) * 1e6

    def to_host(self, device_t: np.ndarray | float) -> np.ndarray:
        return self.host_t0 + self.skew * (np.asarray(device_t, dtype=np.float64) - self.device_t0)


@dataclass(frozen=True)
class ClockModel:
    """The segments of one device's clock, in order."""

    segments: tuple[ClockSegment, ...]

    def to_host(self, device_t: np.ndarray, segment: np.ndarray) -> np.ndarray:
        """Host time (s) of device times ``device_t`` (s) lying in segments ``segment``."""
        d = np.asarray(device_t, dtype=np.float64)
        seg = np.asarray(segment, dtype=np.int64)
        t0 = np.array([s.device_t0 for s in self.segments])
        h0 = np.array([s.host_t0 for s in self.segments])
        k = np.array([s.skew for s in self.segments])
        return h0[seg] + k[seg] * (d - t0[seg])

    @property
    def drift_ppm(self) -> float:
        """Drift of the device clock (ppm), weighted by each segment's device-time span."""
        w = np.array([max(s.device_span_s, 1e-9) for s in self.segments])
        return float(np.average([s.drift_ppm for s in self.segments], weights=w))


def find_segments(
    device_t: np.ndarray,
    host_t: np.ndarray,
    *,
    reset_step_s: float = 1.0,
    max_latency_s: float = 2.0,
    long_gap_s: float = 5.0,
) -> np.ndarray:
    """Segment index (0, 1, ...) of each frame, frames in arrival order."""
    d = np.asarray(device_t, dtype=np.float64)
    h = np.asarray(host_t, dtype=np.float64)
    seg = np.zeros(d.size, dtype=np.int64)
    if d.size < 2:
        return seg
    dd, dh = np.diff(d), np.diff(h)
    brk = (dd < -reset_step_s) | (dd > dh + max_latency_s) | (dd > long_gap_s)
    seg[1:] = np.cumsum(brk)
    return seg


def _line_to_segment(line: Line, index: int, d: np.ndarray, h: np.ndarray) -> ClockSegment:
    return ClockSegment(
        index=index,
        device_t0=line.x0,
        host_t0=line.x0 + line.intercept,
        skew=1.0 + line.slope,
        frames=int(d.size),
        device_span_s=float(d.max() - d.min()) if d.size else 0.0,
        host_start_s=float(np.min(h)) if h.size else float("nan"),
        host_end_s=float(np.max(h)) if h.size else float("nan"),
        fit=line.fit,
    )


def _uncertainty(
    x: np.ndarray, r: np.ndarray, h: np.ndarray, line: Line, bin_s: float, **kw
) -> float:
    """RMS model error estimate (s) of a fitted lower envelope (``h``: receive times)."""
    span = float(x.max() - x.min())
    if span <= 0:
        return 0.0
    # (1) two fits on interleaved halves (alternate 1 s blocks): their difference has twice
    # the RMS error of a single fit on half the data.
    block = np.floor((x - x.min()) / 1.0).astype(np.int64) % 2 == 0
    parts = []
    for sel in (block, ~block):
        if np.count_nonzero(sel) >= 2:
            parts.append(fit_lower_envelope(x[sel], r[sel], bin_s=bin_s, group=h[sel], **kw))
    half = 0.0
    if len(parts) == 2:
        xs = np.linspace(x.min(), x.max(), 64)
        half = float(np.sqrt(np.mean((parts[0](xs) - parts[1](xs)) ** 2)) / 2.0)
    # (2) how well the latency floor is defined: the spread of the minima of 2 s windows above
    # the line, divided by the square root of their number (the line averages over windows).
    _wx, wr = bin_minima(x, r - line(x), 2.0)
    floor = float(np.sqrt(np.mean((wr - np.median(wr)) ** 2))) if wr.size > 2 else 0.0
    return float(np.hypot(half, floor / np.sqrt(max(wr.size, 1))))


def fit_clock(
    device_t: np.ndarray,
    host_t: np.ndarray,
    segment: np.ndarray | None = None,
    *,
    bin_s: float = 0.05,
    min_span_s: float = 2.0,
    estimate_uncertainty: bool = True,
    method: str = "ml",
    period_s: float | None = None,
) -> ClockModel:
    """Whole-recording clock model from every frame's device time and host receive time (s).

    ``segment`` per frame (from :func:`find_segments`, computed if None). A segment too short
    to tell its drift takes the slope of the longest segment. ``method``: the line fit of
    :func:`devices.timesync.envelope.fit_lower_envelope`; the default "ml" is the
    maximum-likelihood fit of ``latencyfit`` (frames with equal receive time are one read),
    ``period_s`` the sample period.
    """
    d = np.asarray(device_t, dtype=np.float64)
    h = np.asarray(host_t, dtype=np.float64)
    if d.size == 0:
        raise ValueError("fit_clock: no frames")
    seg = find_segments(d, h) if segment is None else np.asarray(segment, dtype=np.int64)
    ids = np.unique(seg)
    sel = {int(i): seg == i for i in ids}
    spans = {i: float(np.ptp(d[m])) for i, m in sel.items()}
    longest = max(spans, key=spans.get)
    order = [longest] + [i for i in sel if i != longest]
    lines: dict[int, Line] = {}
    prior = 0.0
    for i in order:
        m = sel[i]
        lines[i] = fit_lower_envelope(
            d[m],
            h[m] - d[m],
            bin_s=bin_s,
            min_span_s=min_span_s,
            prior_slope=prior,
            method=method,
            group=h[m],
            period_s=period_s,
        )
        if i == longest:
            prior = lines[i].slope
    segments = []
    for i in sorted(sel):
        m = sel[i]
        x, r = d[m], h[m] - d[m]
        s = _line_to_segment(lines[i], int(i), x, h[m])
        res = r - lines[i](x)
        unc = 0.0
        if estimate_uncertainty:
            unc = _uncertainty(
                x,
                r,
                h[m],
                lines[i],
                bin_s,
                min_span_s=min_span_s,
                prior_slope=prior,
                method=method,
                period_s=period_s,
            )
        segments.append(
            ClockSegment(
                **{
                    **s.__dict__,
                    "jitter_s": float(np.std(res)),
                    "latency_p99_s": float(np.percentile(res, 99)),
                    "uncertainty_s": unc,
                }
            )
        )
    return ClockModel(tuple(segments))


class CausalClock:
    """Online clock model for the live view: feed batches of frames as they arrive.

    Keeps only the lower hull of what it has seen in the current segment (a few hundred points
    at most), so each update is cheap. After a clock reset or a long gap it starts a new
    segment, keeping the previous drift as the prior slope until the new one has
    ``min_span_s`` of data.

    Host times follow device times: when a batch that arrived faster than all before lowers the
    model (early on, or after a loaded host delayed the first reads), its first frames would map
    before frames of earlier batches with smaller device times; they get the latest such host
    time instead (within a clock segment a later sample cannot have been taken earlier). A live
    view or an LSL stream thus never shows two samples in swapped order. (A frame that arrives
    out of order, with a device time before one already seen, keeps its own time.)
    """

    def __init__(
        self,
        *,
        bin_s: float = 0.05,
        min_span_s: float = 2.0,
        reset_step_s: float = 1.0,
        max_latency_s: float = 2.0,
        long_gap_s: float = 5.0,
    ) -> None:
        self.bin_s = bin_s
        self.min_span_s = min_span_s
        self._seg_kw = dict(
            reset_step_s=reset_step_s, max_latency_s=max_latency_s, long_gap_s=long_gap_s
        )
        self.segment_index = -1
        self._hx = np.zeros(0)
        self._hr = np.zeros(0)
        self._last: tuple[float, float] | None = None
        self._prior = 0.0
        self.line: Line | None = None
        self._floor: tuple[float, float] | None = None  # (latest device time, its host time)

    def update(self, device_t: np.ndarray, host_t: np.ndarray) -> np.ndarray:
        """Add frames (arrival order); returns their host times under the updated model."""
        d = np.atleast_1d(np.asarray(device_t, dtype=np.float64))
        h = np.atleast_1d(np.asarray(host_t, dtype=np.float64))
        if d.size == 0:
            return d
        if self._last is not None:
            d_all = np.concatenate(([self._last[0]], d))
            h_all = np.concatenate(([self._last[1]], h))
            seg = find_segments(d_all, h_all, **self._seg_kw)[1:]
        else:
            seg = find_segments(d, h, **self._seg_kw) + 1
        self._last = (float(d[-1]), float(h[-1]))
        out = np.empty_like(d)
        starts = np.flatnonzero(np.diff(seg, prepend=-1))
        bounds = [*starts.tolist(), d.size]
        for a, b in itertools.pairwise(bounds):
            if seg[a] > 0 or self.line is None:
                self._new_segment()
            self._add(d[a:b], h[a:b])
            out[a:b] = self._monotone(d[a:b], self.to_host(d[a:b]))
        return out

    def _monotone(self, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        """``t`` (host times of device times ``d`` under the current line) raised to the host
        time returned for the latest earlier device time of this segment."""
        if self._floor is not None:
            d0, t0 = self._floor
            t = np.where(d > d0, np.maximum(t, t0), t)
        k = int(np.argmax(d))
        if self._floor is None or d[k] > self._floor[0]:
            self._floor = (float(d[k]), float(t[k]))
        return t

    def _new_segment(self) -> None:
        if self.line is not None:
            self._prior = self.line.slope
        self.segment_index += 1
        self._floor = None
        self._hx = np.zeros(0)
        self._hr = np.zeros(0)
        self.line = None

    def _add(self, d: np.ndarray, h: np.ndarray) -> None:
        bx, br = bin_minima(d, h - d, self.bin_s)
        x = np.concatenate((self._hx, bx))
        r = np.concatenate((self._hr, br))
        o = np.argsort(x, kind="stable")
        x, r = x[o], r[o]
        # equal x (a bin split over two batches): keep the lower point
        keep = np.ones(x.size, dtype=bool)
        same = np.flatnonzero(np.diff(x) == 0)
        keep[np.where(r[same] <= r[same + 1], same + 1, same)] = False
        self._hx, self._hr = lower_hull(x[keep], r[keep])
        self.line = fit_lower_envelope(
            self._hx,
            self._hr,
            bin_s=self.bin_s,
            min_span_s=self.min_span_s,
            prior_slope=self._prior,
        )

    def to_host(self, device_t: np.ndarray | float) -> np.ndarray:
        """Host time (s) of device times in the current segment, under the current model."""
        if self.line is None:
            raise ValueError("CausalClock.to_host: no frames yet")
        d = np.asarray(device_t, dtype=np.float64)
        return d + self.line(d)

    @property
    def drift_ppm(self) -> float:
        """Current drift estimate (ppm) of the device clock relative to the host."""
        slope = self.line.slope if self.line is not None else self._prior
        return (1.0 / (1.0 + slope) - 1.0) * 1e6


def causal_host_times(
    device_t: np.ndarray,
    host_t: np.ndarray,
    *,
    update_s: float = 0.25,
    **kwargs,
) -> np.ndarray:
    """Replay a recording through :class:`CausalClock` in batches of ``update_s`` of receive
    time; returns each frame's host time as the live view would have shown it."""
    d = np.asarray(device_t, dtype=np.float64)
    h = np.asarray(host_t, dtype=np.float64)
    out = np.empty_like(d)
    if d.size == 0:
        return out
    clock = CausalClock(**kwargs)
    key = np.floor((h - h[0]) / update_s).astype(np.int64)
    cuts = np.flatnonzero(np.diff(key)) + 1
    bounds = [0, *cuts.tolist(), d.size]
    for a, b in itertools.pairwise(bounds):
        out[a:b] = clock.update(d[a:b], h[a:b])
    return out
