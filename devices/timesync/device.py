"""One device's stream put on host time: unwrap, device time, segments, clock model, report."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.counters import (
    COUNTER_WRAP_16,
    SAMPLE_TIME_FINE_HZ,
    CounterAnalysis,
    analyse_counter,
    unwrap,
)
from devices.timesync.clockmodel import ClockModel, causal_host_times, find_segments, fit_clock
from devices.timesync.counters import detect_stf_wrap, stf_wrap_for_product
from devices.timesync.devicetime import device_time_s, estimate_rate_hz
from devices.timesync.report import SyncReport

__all__ = ["DRIFT_BOUND_SIGMAS", "DeviceSync", "sync_device"]

#: The drift bound of the report, in standard deviations of the model's slope error.
DRIFT_BOUND_SIGMAS = 4.0
_STF_RMS_S = 1.0 / SAMPLE_TIME_FINE_HZ / np.sqrt(12.0)  # rounding of SampleTimeFine (0.1 ms ticks)


@dataclass
class DeviceSync:
    """A device's frames on host time. Per-frame arrays are in arrival order.

    ``device_time_s``: unwrapped device time; ``segment``: clock segment; ``counter``:
    unwrapped PacketCounter (or None); ``receive_s``: host receive time; ``host_time_s``: the
    sample's host time from the whole-recording model; ``causal_host_time_s``: from the causal
    model (None unless asked for); ``order``: indices of the frames sorted by host time with
    duplicates removed (use it to build the device's time series); ``counters``: per segment;
    ``method``: how it was put on host time (report ``method``); ``reference``: the name (the
    caller's) of the device whose timeline it was aligned to by hardware sync, else "".
    """

    device_time_s: np.ndarray
    segment: np.ndarray
    counter: np.ndarray | None
    receive_s: np.ndarray
    host_time_s: np.ndarray
    causal_host_time_s: np.ndarray | None
    order: np.ndarray
    model: ClockModel
    counters: list[CounterAnalysis]
    rate_hz: float
    method: str = "envelope"
    reference: str = ""

    def report(self, host_origin_s: float = 0.0, others_uncertainty_s: float = 0.0) -> SyncReport:
        """This device's :class:`SyncReport`; ``others_uncertainty_s``: the largest model
        uncertainty among the other devices of the session (0 for a single device)."""
        segs = self.model.segments
        first = segs[0]
        # device time at host time host_origin_s, under the first segment's model
        d0 = first.device_t0 + (host_origin_s - first.host_t0) / first.skew
        n = np.array([s.frames for s in segs], dtype=np.float64)
        jitter = float(np.sqrt(np.average([s.jitter_s**2 for s in segs], weights=n)))
        unc = float(np.sqrt(np.average([s.uncertainty_s**2 for s in segs], weights=n)))
        # a time error of RMS u that is all slope over a span T has slope error u·√12/T
        span = np.array([max(s.device_span_s, 1e-9) for s in segs])
        slope_unc = [
            DRIFT_BOUND_SIGMAS * np.sqrt(12.0) * np.hypot(s.uncertainty_s, _STF_RMS_S) / t
            for s, t in zip(segs, span, strict=True)
        ]
        drift_unc = float(np.average(slope_unc, weights=span)) * 1e6
        gaps = sum(c.gaps for c in self.counters)
        missing = sum(c.missing for c in self.counters)
        return SyncReport(
            drift_ppm=self.model.drift_ppm,
            drift_uncertainty_ppm=drift_unc,
            offset_s=float(d0 - host_origin_s),
            jitter_ms=jitter * 1e3,
            alignment_uncertainty_ms=float(np.hypot(unc, others_uncertainty_s)) * 1e3,
            model_uncertainty_ms=unc * 1e3,
            gaps=gaps,
            gap_total_s=missing / self.rate_hz if self.rate_hz else 0.0,
            missing_frames=missing,
            duplicates=sum(c.duplicates for c in self.counters),
            out_of_order=sum(c.out_of_order for c in self.counters),
            segments=len(segs),
            frames=int(self.order.size),
            rate_hz=float(self.rate_hz),
            method=self.method,
            clock_fit="+".join(dict.fromkeys(s.fit for s in segs)),
        )

    @property
    def model_uncertainty_s(self) -> float:
        segs = self.model.segments
        n = np.array([s.frames for s in segs], dtype=np.float64)
        return float(np.sqrt(np.average([s.uncertainty_s**2 for s in segs], weights=n)))


def _unwrap_stf(stf: np.ndarray, receive_s: np.ndarray, wrap: int) -> np.ndarray:
    s = np.asarray(stf, dtype=np.float64)
    out = np.full(s.shape, np.nan)
    have = np.isfinite(s)
    if have.any():
        out[have] = unwrap(
            s[have].astype(np.int64),
            wrap,
            host_time_s=receive_s[have],
            ticks_per_s=SAMPLE_TIME_FINE_HZ,
        )
    return out


def sync_device(
    receive_s: np.ndarray,
    *,
    counter: np.ndarray | None = None,
    sample_time_fine: np.ndarray | None = None,
    rate_hz: float | None = None,
    counter_wrap: int = COUNTER_WRAP_16,
    stf_wrap: int | None = None,
    product_code: str | None = None,
    causal: bool = False,
    reset_step_s: float = 1.0,
    long_gap_s: float = 5.0,
) -> DeviceSync:
    """Put one device's inertial frames on host time.

    ``receive_s``: host receive time of each frame (s, arrival order; see
    :func:`devices.timesync.receive.receive_times`); ``counter``: PacketCounter as sent;
    ``sample_time_fine``: SampleTimeFine as sent (NaN where a frame has none) — pass only
    frames of inertial messages; ``rate_hz``: the configured output rate (estimated if None);
    ``stf_wrap``: SampleTimeFine wrap (from ``product_code``, else detected).
    """
    h = np.asarray(receive_s, dtype=np.float64)
    if h.ndim != 1 or h.size < 2:
        raise ValueError("sync_device: need at least two frames with receive times")
    if not np.all(np.isfinite(h)):
        raise ValueError("sync_device: receive times must be finite")
    stf_u = None
    if sample_time_fine is not None and np.isfinite(np.asarray(sample_time_fine, float)).any():
        raw = np.asarray(sample_time_fine, dtype=np.float64)
        wrap = stf_wrap or detect_stf_wrap(
            raw[np.isfinite(raw)].astype(np.int64), stf_wrap_for_product(product_code)
        )
        stf_u = _unwrap_stf(raw, h, wrap)
    c_u = None
    if counter is not None:
        c_u = unwrap(np.asarray(counter), counter_wrap)  # signed first, to estimate the rate
    rate = rate_hz or estimate_rate_hz(stf_u, c_u, h)
    if not rate or rate <= 0:
        raise ValueError("sync_device: cannot tell the sample rate; pass rate_hz")
    if counter is not None:
        c_u = unwrap(np.asarray(counter), counter_wrap, host_time_s=h, ticks_per_s=rate)
    d = device_time_s(stf_u, c_u, rate)
    seg = find_segments(d, h, reset_step_s=reset_step_s, long_gap_s=long_gap_s)
    model = fit_clock(d, h, seg, period_s=1.0 / rate)
    host = model.to_host(d, seg)
    causal_h = None
    if causal:
        causal_h = causal_host_times(d, h, reset_step_s=reset_step_s, long_gap_s=long_gap_s)
    counters = []
    key = c_u if c_u is not None else np.round(d * rate).astype(np.int64)
    for i in np.unique(seg):
        counters.append(analyse_counter(key[seg == i]))
    # unique samples (segment, device time), sorted by host time
    o = np.lexsort((d, seg))
    ds, ss = d[o], seg[o]
    first = np.ones(o.size, dtype=bool)
    first[1:] = (ss[1:] != ss[:-1]) | (np.abs(ds[1:] - ds[:-1]) > 0.25 / rate)
    o = o[first]
    o = o[np.argsort(host[o], kind="stable")]
    return DeviceSync(
        device_time_s=d,
        segment=seg,
        counter=c_u,
        receive_s=h,
        host_time_s=host,
        causal_host_time_s=causal_h,
        order=o,
        model=model,
        counters=counters,
        rate_hz=float(rate),
    )
