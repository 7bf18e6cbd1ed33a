"""Device counters: the one unwrapping of wrapping counters and the SampleTimeFine constants.

Xsens devices send a 16-bit PacketCounter (one count per message, wraps at 65536: every 164 s at
400 Hz; 32 bit on some Awinda stations) and a 32-bit SampleTimeFine (10 kHz ticks; the MTi
10/100 series wrap after one day, at 864,000,000 ticks, other devices at 2^32). Every part of
``devices`` (the Xbus decoder, time sync, the HID decoder, the simulators) takes these numbers
from here and unwraps with :func:`unwrap`, so there is one reading of a wrap.

A step between two frames is taken modulo the wrap. Which multiple of the wrap to add is decided
by the host receive times when they are given (the host clock tells how much time passed, so
even gaps longer than half a wrap unwrap correctly); otherwise the step is read as signed (in
[-wrap/2, wrap/2)), so a late (out-of-order, e.g. retransmitted) frame gets its original,
smaller value instead of being taken for a wrap.

:func:`analyse_counter` is the one analysis of an unwrapped counter (gaps, missing values,
duplicates, reordering), used by the time sync and by the decoder's ``counter_stats``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "COUNTER_WRAP_16",
    "SAMPLE_TIME_FINE_HZ",
    "STF_WRAP_32",
    "STF_WRAP_DAY",
    "CounterAnalysis",
    "analyse_counter",
    "signed_step",
    "unwrap",
    "unwrap_counter",
    "unwrap_sample_time_fine",
]

SAMPLE_TIME_FINE_HZ = 10_000  # SampleTimeFine ticks per second
COUNTER_WRAP_16 = 1 << 16  # PacketCounter wrap
STF_WRAP_DAY = 864_000_000  # SampleTimeFine wrap of the MTi 10/100 series (one day at 10 kHz)
STF_WRAP_32 = 1 << 32  # SampleTimeFine wrap of the other devices


def signed_step(step: np.ndarray, wrap: int | np.ndarray) -> np.ndarray:
    """``step`` (integers) read modulo ``wrap`` as signed, in [-wrap/2, wrap/2) (``wrap`` even,
    a scalar or one per step)."""
    half = np.asarray(wrap) // 2
    return (np.asarray(step, dtype=np.int64) + half) % wrap - half


def unwrap(
    values: np.ndarray,
    wrap: int,
    *,
    host_time_s: np.ndarray | None = None,
    ticks_per_s: float | None = None,
    prev: tuple[int, int] | None = None,
) -> np.ndarray:
    """Unwrap a counter that wraps at ``wrap`` into monotonic int64 values.

    ``values``: the counter as sent, one per frame in arrival order (integers in [0, wrap); NaN
    is not allowed). With ``host_time_s`` (receive time per frame, s) and ``ticks_per_s`` (counts
    per second: the sample rate for PacketCounter, :data:`SAMPLE_TIME_FINE_HZ` for
    SampleTimeFine) each step is the one closest to what the elapsed host time predicts; without
    them each step is read as signed. ``prev`` = (last value as sent, its unwrapped value) from an
    earlier piece of the same stream continues that piece; without it the first value is kept.
    """
    v = np.asarray(values)
    if v.ndim != 1:
        raise ValueError(f"unwrap: counter must be 1-D, got shape {v.shape}")
    v = v.astype(np.int64) % int(wrap)
    if v.size == 0:
        return v
    start_raw, start = (int(v[0]), int(v[0])) if prev is None else (int(prev[0]), int(prev[1]))
    step = np.diff(v, prepend=start_raw) % wrap  # in [0, wrap)
    if host_time_s is not None and ticks_per_s:
        if prev is not None:
            raise ValueError("unwrap: prev continues a signed unwrapping, not a host-timed one")
        h = np.asarray(host_time_s, dtype=np.float64)
        expected = np.diff(h, prepend=h[0]) * float(ticks_per_s)
        step = step + wrap * np.round((expected - step) / wrap).astype(np.int64)
    else:
        step = signed_step(step, wrap)
    return start + np.cumsum(step)


def unwrap_counter(
    raw: np.ndarray, bits: int = 16, prev: tuple[int, int] | None = None
) -> np.ndarray:
    """:func:`unwrap` of a ``bits``-bit counter whose values < 0 mean "absent" (they stay -1).

    ``prev`` = (last raw, its unwrapped value) from an earlier piece of the same stream.
    """
    raw = np.asarray(raw, dtype=np.int64)
    out = np.full(raw.shape, -1, dtype=np.int64)
    sel = np.flatnonzero(raw >= 0)
    if sel.size:
        out[sel] = unwrap(raw[sel], 1 << bits, prev=prev)
    return out


def unwrap_sample_time_fine(raw: np.ndarray, prev: tuple[int, int] | None = None) -> np.ndarray:
    """Unwrap SampleTimeFine of a device whose wrap is not known (negative = absent -> -1) into
    int64 ticks.

    A large backwards step is a wrap: at one day (:data:`STF_WRAP_DAY`) if the value before it
    was below that, else at 2^32. Small backwards steps (retransmissions) are kept as they are.
    Where the wrap is known, use :func:`unwrap` with it.
    """
    raw = np.asarray(raw, dtype=np.int64)
    out = np.full(raw.shape, -1, dtype=np.int64)
    sel = np.flatnonzero(raw >= 0)
    if sel.size == 0:
        return out
    v = raw[sel]
    start_raw, start_un = (v[0], v[0]) if prev is None else prev
    before = np.concatenate(([start_raw], v[:-1]))
    d = v - before
    modulus = np.where(before < STF_WRAP_DAY, STF_WRAP_DAY, STF_WRAP_32)
    d = d + np.where(d < -(modulus // 2), modulus, 0)
    out[sel] = start_un + np.cumsum(d)
    return out


@dataclass(frozen=True)
class CounterAnalysis:
    """Gaps, duplicates and reordering of an unwrapped counter (one clock segment).

    ``gaps``: number of runs of missing counter values; ``missing``: number of missing values;
    ``duplicates``: frames whose counter value was already received; ``out_of_order``: frames
    that arrived after a frame with a higher counter (e.g. wireless retransmissions) and were not
    duplicates; ``gap_after``: for each gap the last counter value before it and ``gap_length``
    the number of values missing there.
    """

    frames: int
    gaps: int
    missing: int
    duplicates: int
    out_of_order: int
    gap_after: np.ndarray
    gap_length: np.ndarray
    backward_steps: int = 0


def analyse_counter(unwrapped: np.ndarray) -> CounterAnalysis:
    """Count gaps, duplicates and out-of-order frames of an unwrapped counter (arrival order)."""
    c = np.asarray(unwrapped, dtype=np.int64)
    n = int(c.size)
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return CounterAnalysis(0, 0, 0, 0, 0, empty, empty, 0)
    uniq, first = np.unique(c, return_index=True)
    duplicates = n - int(uniq.size)
    is_first = np.zeros(n, dtype=bool)
    is_first[first] = True
    prev_max = np.maximum.accumulate(c)
    late = np.zeros(n, dtype=bool)
    late[1:] = c[1:] < prev_max[:-1]
    out_of_order = int(np.count_nonzero(late & is_first))
    d = np.diff(uniq)
    at = np.flatnonzero(d > 1)
    return CounterAnalysis(
        frames=n,
        gaps=int(at.size),
        missing=int((d[at] - 1).sum()),
        duplicates=duplicates,
        out_of_order=out_of_order,
        gap_after=uniq[at],
        gap_length=d[at] - 1,
        backward_steps=int(np.count_nonzero(np.diff(c) < 0)),
    )
