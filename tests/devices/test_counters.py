"""devices.counters: the one unwrapping shared by the Xbus decoder and time sync."""

from __future__ import annotations

import numpy as np
import pytest

from devices.counters import COUNTER_WRAP_16, signed_step, unwrap, unwrap_counter


def test_unwrap_continues_an_earlier_piece_with_prev():
    true = np.arange(60_000, 200_000, 7, dtype=np.int64)
    sent = true % COUNTER_WRAP_16
    whole = unwrap(sent, COUNTER_WRAP_16)
    cut = 5000
    first = unwrap(sent[:cut], COUNTER_WRAP_16)
    rest = unwrap(sent[cut:], COUNTER_WRAP_16, prev=(int(sent[cut - 1]), int(first[-1])))
    np.testing.assert_array_equal(whole, true)
    np.testing.assert_array_equal(np.concatenate([first, rest]), true)


def test_unwrap_counter_keeps_absent_values_and_is_unwrap_elsewhere():
    true = np.array([65534, 65535, 65536, 65538, 65537], dtype=np.int64)  # one late frame
    raw = true % COUNTER_WRAP_16
    raw_with_gaps = np.insert(raw, 2, -1)
    got = unwrap_counter(raw_with_gaps)
    assert got[2] == -1
    np.testing.assert_array_equal(np.delete(got, 2), true)
    np.testing.assert_array_equal(np.delete(got, 2), unwrap(raw, COUNTER_WRAP_16))


def test_signed_step_range_and_host_timed_prev_is_refused():
    d = signed_step(np.array([0, 1, 32767, 32768, 65535]), COUNTER_WRAP_16)
    assert d.tolist() == [0, 1, 32767, -32768, -1]
    with pytest.raises(ValueError, match="prev"):
        unwrap(np.array([1, 2]), 16, host_time_s=np.array([0.0, 1.0]), ticks_per_s=1.0, prev=(0, 0))


def test_one_counter_analysis_for_the_decoder_and_the_time_sync():
    """``counter_stats`` (the decoder's, in ``armtrack inspect``) reads ``analyse_counter`` (the
    time sync's): the same gaps, missing values and duplicates; its ``out_of_order`` counts steps
    back in arrival order, the analysis's late first arrivals."""
    from devices.counters import analyse_counter
    from devices.xbus.counters import counter_stats

    c = np.array([1, 2, 5, 3, 4, 4, 9, 10, 6, 11], dtype=np.int64)  # 3,4 and 6 late; 4 twice
    a = analyse_counter(c)
    s = counter_stats(c, c)
    assert (s.gaps, s.missing, s.duplicates) == (a.gaps, a.missing, a.duplicates) == (1, 2, 1)
    assert a.backward_steps == s.out_of_order == 2  # 5 -> 3 and 10 -> 6
    assert a.out_of_order == 3  # 3, 4 and 6 came after a higher counter (the second 4 is a dup)
    assert list(a.gap_after) == [6] and list(a.gap_length) == [2]  # 7 and 8 never came
