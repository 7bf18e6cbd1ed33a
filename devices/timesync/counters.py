"""Which wrap a SampleTimeFine stream has. The unwrapping, the constants and the analysis of
gaps, duplicates and reordering are :mod:`devices.counters`.
"""

from __future__ import annotations

import re

import numpy as np

from devices.counters import SAMPLE_TIME_FINE_HZ, STF_WRAP_32, STF_WRAP_DAY

__all__ = ["detect_stf_wrap", "stf_wrap_for_product"]


def stf_wrap_for_product(product_code: str | None) -> int | None:
    """SampleTimeFine wrap for a product code: one day for MTi 10/100-series, else 2^32.

    Returns None when the product code is unknown (use :func:`detect_stf_wrap`).
    """
    if not product_code:
        return None
    m = re.match(r"MTI-(?:G-)?(\d+)", product_code.strip().upper())
    if m and int(m.group(1)) in (10, 20, 30, 100, 200, 300, 700, 710):
        return STF_WRAP_DAY
    return STF_WRAP_32


def detect_stf_wrap(stf: np.ndarray, hint: int | None = None) -> int:
    """The SampleTimeFine wrap of a stream: 2^32 if any value reaches one day, one day if the
    stream steps from the last 10 s before one day to the first 10 s after zero, else ``hint``
    (or 2^32)."""
    s = np.asarray(stf, dtype=np.int64)
    if s.size and int(s.max()) >= STF_WRAP_DAY:
        return STF_WRAP_32
    if s.size > 1:
        near = 10 * SAMPLE_TIME_FINE_HZ
        wrapped = (s[:-1] >= STF_WRAP_DAY - near) & (s[1:] < near)
        if wrapped.any():
            return STF_WRAP_DAY
    return hint or STF_WRAP_32
