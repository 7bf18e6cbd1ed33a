"""Gap statistics of a device's PacketCounter, as the decoder reports them (the unwrapping and the
analysis itself are :mod:`devices.counters`).

Wireless stations retransmit, so frames can arrive out of order: a late frame fills its hole in
the counts of missing values and is counted as out of order.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from devices.counters import analyse_counter

__all__ = ["CounterStats", "counter_stats"]


@dataclass(frozen=True, slots=True)
class CounterStats:
    """Summary of a counter sequence: first/last as sent, gaps = number of missing runs."""

    frames: int
    first: int | None
    last: int | None
    gaps: int
    missing: int
    duplicates: int
    out_of_order: int

    def as_dict(self) -> dict:
        """Plain dict (JSON-ready)."""
        return asdict(self)


def counter_stats(raw: np.ndarray, unwrapped: np.ndarray) -> CounterStats:
    """Gaps (runs of missing values), duplicates and out-of-order arrivals of a counter.

    Missing values and gaps come from the set of values received (a late frame fills its hole);
    ``out_of_order`` counts backward steps in arrival order, ``duplicates`` repeated values.
    """
    raw = np.asarray(raw)
    sel = raw >= 0
    r = raw[sel]
    if r.size == 0:
        return CounterStats(int(raw.size), None, None, 0, 0, 0, 0)
    a = analyse_counter(np.asarray(unwrapped)[sel])
    return CounterStats(
        frames=int(raw.size),
        first=int(r[0]),
        last=int(r[-1]),
        gaps=a.gaps,
        missing=a.missing,
        duplicates=a.duplicates,
        out_of_order=a.backward_steps,
    )
