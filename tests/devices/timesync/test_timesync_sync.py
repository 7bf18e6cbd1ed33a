"""Clock models and alignment on synthetic streams with known truth (devices.timesync).

Requirements (issue 4): after the first 10 s the inter-device alignment error is under 1 ms RMS
and 3 ms at worst; the drift estimate is within 2 ppm given more than a minute of data; also
with gaps, a clock reset, a device that starts late, reordered and duplicated frames, counter
and SampleTimeFine wrap-around.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from devices.timesync import (
    STF_WRAP_32,
    STF_WRAP_DAY,
    CausalClock,
    fit_lower_envelope,
    receive_times,
    sync_device,
)
from devices.timesync.hwsync import (
    SYNC_IN_MARKER,
    SYNC_OUT_MARKER,
    align_on_markers,
    shared_counter_sync,
)
from devices.timesync.live import LiveDeviceClock
from devices.timesync.synth import SynthDevice, synth_stream


def _sync(stream, *, causal=True, **kw):
    rx = receive_times(stream.frame_end, stream.read_end, stream.read_s)
    np.testing.assert_array_equal(rx, stream.receive_s)
    return sync_device(
        rx,
        counter=stream.counter,
        sample_time_fine=kw.pop("stf", stream.stf),
        rate_hz=stream.settings.rate_hz,
        causal=causal,
        **kw,
    )


def _relative_error(sa, ea, sb, eb, after_s=10.0):
    """Alignment error of device b relative to device a (s), at b's samples after after_s."""
    oa = np.argsort(sa.true_s)
    rel = eb - np.interp(sb.true_s, sa.true_s[oa], ea[oa])
    return rel[(sb.true_s > after_s) & (sb.true_s < sa.true_s.max())]


def _check_alignment(rel):
    rms, worst = float(np.sqrt(np.mean(rel**2))), float(np.max(np.abs(rel)))
    assert rms < 1e-3, f"alignment RMS {rms * 1e3:.3f} ms"
    assert worst < 3e-3, f"alignment max {worst * 1e3:.3f} ms"
    return rms, worst


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_two_drifting_devices_bursts_and_spikes(seed):
    rng = np.random.default_rng(seed)
    a = synth_stream(
        SynthDevice(drift_ppm=-40, duration_s=90, stf_start=1_234_567, spike_max_s=0.05), rng
    )
    # b starts 4 s late, and its one-day SampleTimeFine wraps 20 s into the recording
    b = synth_stream(
        SynthDevice(
            drift_ppm=35,
            start_s=4.0,
            duration_s=86,
            stf_start=STF_WRAP_DAY - 200_000,
            stf_wrap=STF_WRAP_DAY,
            counter_start=65_000,
        ),
        rng,
    )
    ya, yb = _sync(a), _sync(b, product_code="MTi-30-2A5G4")
    assert np.all(np.diff(yb.device_time_s) > 0)  # wrap unwrapped
    for y, s in ((ya, a), (yb, b)):
        assert len(y.model.segments) == 1
        assert abs(y.model.drift_ppm - s.settings.drift_ppm) < 2.0
        rep = y.report()
        assert rep.gaps == 0 and rep.duplicates == 0 and rep.segments == 1
        assert rep.offset_s == pytest.approx(s.stf[0] / 1e4 - s.true_s[0], abs=2e-3)
    for attr in ("host_time_s", "causal_host_time_s"):
        ea = getattr(ya, attr) - a.true_s
        eb = getattr(yb, attr) - b.true_s
        _check_alignment(_relative_error(a, ea, b, eb))


SEEDS_60S = range(10)  # the first ten seeds, not chosen: bench_timesync.py shows twenty


def test_drift_within_2_ppm_after_60_s():
    """The issue's scenario for 60 s: -40 and +35 ppm, different offsets, 16 ms bursts, OS
    delay (exponential, 0.3 ms mean) and latency spikes of up to 50 ms on 2 % of the reads.
    Every drift estimate of the first ten seeds is within 2 ppm; the lower-envelope fit it
    replaced (least squares on the hull) is printed beside it (it misses 2 ppm on some)."""
    ml, hull = [], []
    for seed in SEEDS_60S:
        rng = np.random.default_rng(100 + seed)
        for drift, start, stf0 in ((-40.0, 0.0, 5_000), (35.0, 0.7, 200_000)):
            s = synth_stream(
                SynthDevice(drift_ppm=drift, start_s=start, duration_s=60.0, stf_start=stf0),
                rng,
            )
            y = _sync(s, causal=False)
            assert y.report().clock_fit == "ml"  # the ML fit itself, not its fall-back
            ml.append(y.model.drift_ppm - drift)
            d = y.device_time_s
            slope = fit_lower_envelope(d, y.receive_s - d, method="lsq").slope
            hull.append((1.0 / (1.0 + slope) - 1.0) * 1e6 - drift)
    ml, hull = np.abs(ml), np.abs(hull)
    print(
        f"drift error after 60 s over {ml.size} estimates: ML worst {ml.max():.2f} ppm, "
        f"RMS {np.sqrt(np.mean(ml**2)):.2f}; hull worst {hull.max():.2f}, "
        f"RMS {np.sqrt(np.mean(hull**2)):.2f}"
    )
    assert ml.max() < 2.0
    assert np.sqrt(np.mean(ml**2)) < 0.8 * np.sqrt(np.mean(hull**2))


def test_gaps_reset_reordering_duplicates():
    rng = np.random.default_rng(7)
    a = synth_stream(SynthDevice(drift_ppm=-25, duration_s=100), rng)
    b = synth_stream(
        SynthDevice(
            drift_ppm=30,
            duration_s=100,
            stf_start=50_000,
            drop=[(15.0, 0.3), (30.0, 0.05), (45.0, 8.0)],  # the last one is a long gap
            reset_at_s=70.0,
            out_of_order_prob=0.01,
            duplicate_prob=0.005,
        ),
        rng,
    )
    ya, yb = _sync(a), _sync(b)
    rep = yb.report()
    assert rep.segments == 3  # split at the long gap and at the reset
    assert rep.gaps == 2  # the two short gaps (the long one and the reset start new segments)
    assert rep.missing_frames == 30 + 5
    assert rep.gap_total_s == pytest.approx(0.35, abs=0.011)
    assert rep.out_of_order > 0 and rep.duplicates > 0
    assert rep.duplicates == b.sample.size - np.unique(b.sample).size
    # each unique sample once, in time order
    assert yb.order.size == np.unique(b.sample).size
    assert np.all(np.diff(yb.host_time_s[yb.order]) > 0)
    ea = ya.host_time_s - a.true_s
    eb = yb.host_time_s - b.true_s
    _check_alignment(_relative_error(a, ea, b, eb))
    # the causal form needs some seconds after each new segment; check it away from them
    ec = yb.causal_host_time_s - b.true_s
    rel = _relative_error(a, ya.causal_host_time_s - a.true_s, b, ec)
    t = b.true_s[(b.true_s > 10.0)]
    away = ~(((t > 53) & (t < 63)) | ((t > 70) & (t < 80)))
    _check_alignment(rel[away])


def test_counter_only_device_16bit_wrap_at_400hz():
    """No SampleTimeFine: device time from PacketCounter × period; the counter wraps 4 times."""
    rng = np.random.default_rng(3)
    a = synth_stream(SynthDevice(rate_hz=400, drift_ppm=20, duration_s=700, spike_prob=0.01), rng)
    y = _sync(a, stf=None, causal=False)
    assert np.all(np.diff(y.counter[y.order]) == 1)
    assert y.counter[-1] - y.counter[0] == a.sample[-1] - a.sample[0]
    assert abs(y.model.drift_ppm - 20) < 0.5
    err = y.host_time_s - a.true_s
    assert np.std(err) < 2e-4


def test_sample_time_fine_2_32_wrap_and_long_gap():
    rng = np.random.default_rng(4)
    a = synth_stream(
        SynthDevice(
            drift_ppm=-10, duration_s=120, stf_start=STF_WRAP_32 - 300_000, drop=[(50.0, 20.0)]
        ),
        rng,
    )
    y = _sync(a, causal=False, long_gap_s=30.0)
    assert len(y.model.segments) == 1
    assert y.report().gaps == 1 and y.report().gap_total_s == pytest.approx(20.0, abs=0.02)
    assert np.all(np.diff(y.device_time_s) > 0)
    assert abs(y.model.drift_ppm + 10) < 2.0


def test_envelope_lies_below_every_point_and_ignores_spikes():
    rng = np.random.default_rng(5)
    x = np.sort(rng.uniform(0, 100, 20_000))
    r = 0.01 - 30e-6 * x + rng.exponential(0.002, x.size)
    spike = rng.random(x.size) < 0.05
    r[spike] += rng.uniform(0, 0.05, np.count_nonzero(spike))
    line = fit_lower_envelope(x, r)
    assert np.all(r - line(x) >= -1e-12)
    assert line.slope == pytest.approx(-30e-6, abs=1e-6)
    assert line(50.0) == pytest.approx(0.01 - 30e-6 * 50, abs=2e-4)


def test_causal_clock_follows_reset_and_keeps_prior_drift():
    rng = np.random.default_rng(6)
    s = synth_stream(SynthDevice(drift_ppm=40, duration_s=120, reset_at_s=40.0), rng)
    y = _sync(s, causal=False)
    c = CausalClock()
    d, h = y.device_time_s, y.receive_s
    key = np.floor(h / 0.25).astype(np.int64)
    cuts = np.flatnonzero(np.diff(key) | np.diff(y.segment)) + 1  # a batch never spans the reset
    cuts = [0, *cuts.tolist(), d.size]
    drift_at_reset = drift_before = None
    for lo, hi in itertools.pairwise(cuts):
        before = c.drift_ppm
        c.update(d[lo:hi], h[lo:hi])
        if c.segment_index == 1 and drift_at_reset is None:
            drift_at_reset, drift_before = c.drift_ppm, before
    assert c.segment_index == 1
    assert drift_at_reset == pytest.approx(drift_before, abs=1e-9)  # the prior carried over
    assert abs(drift_before - 40) < 10.0
    assert abs(c.drift_ppm - 40) < 2.0  # 80 s after the reset


def test_causal_clock_times_never_go_back():
    """A first batch delayed by a loaded host (50 ms), then one that arrives at once: the model
    drops by 49 ms, more than the 10 ms between samples, and the first frames of the second
    batch would map before the last of the first (the live view then showed two samples
    swapped). They get the last time returned instead; later frames follow the new model."""
    c = CausalClock()
    d1, d2 = np.arange(10) * 0.01, 0.1 + np.arange(10) * 0.01
    t1 = c.update(d1, d1 + 0.050)
    t2 = c.update(d2, d2 + 0.001)
    t = np.concatenate((t1, t2))
    assert np.all(np.diff(t) >= 0)
    assert t2[0] == t1[-1]  # held, not moved back
    assert t2[-1] == pytest.approx(d2[-1] + 0.001, abs=1e-9)  # the new model once it is later
    # the unclamped model would have gone back
    assert c.to_host(d2[0]) < t1[-1] - 0.01


def test_hardware_sync_pulses():
    """a emits a SyncOut pulse every 0.5 s; b has huge receive jitter (a wireless link)."""
    rng = np.random.default_rng(8)
    a = synth_stream(SynthDevice(drift_ppm=-30, duration_s=60, sync_out_period_s=0.5), rng)
    b = synth_stream(
        SynthDevice(drift_ppm=25, duration_s=60, os_jitter_s=0.01, spike_prob=0.5, burst_s=0.05),
        rng,
    )
    pulses = a.true_s[(a.status & SYNC_OUT_MARKER) != 0]
    ya, yb = _sync(a, causal=False), _sync(b, causal=False)
    ea = ya.host_time_s - a.true_s
    # (1) b stamps each pulse with its device time (TriggerIndication): exact alignment
    b_dev_at = lambda t: np.interp(t, b.true_s, yb.device_time_s)  # noqa: E731
    yt = align_on_markers(ya, a.status, yb, other_trigger_device_s=b_dev_at(pulses[1:-1]))
    assert yt.method == "trigger" and yt.report().method == "trigger"
    rel = _relative_error(a, ea, b, yt.host_time_s - b.true_s, after_s=1.0)
    assert np.sqrt(np.mean(rel**2)) < 1e-4
    # (2) only SyncIn markers on b's first sample after each pulse: within one sample period
    k = np.searchsorted(b.true_s, pulses)
    b_status = b.status.copy()
    b_status[k[k < b.true_s.size]] |= SYNC_IN_MARKER
    ym = align_on_markers(ya, a.status, yb, b_status)
    rel = _relative_error(a, ea, b, ym.host_time_s - b.true_s, after_s=1.0)
    assert np.max(np.abs(rel)) < 1.0 / b.settings.rate_hz
    # (3) b's transport has 25 ms more latency (another kind of link): receive times cannot
    # show it, the markers can
    late = _sync(b, causal=False)
    late = sync_device(
        late.receive_s + 0.025, counter=b.counter, sample_time_fine=b.stf, rate_hz=100
    )
    soft = _relative_error(a, ea, b, late.host_time_s - b.true_s, after_s=1.0)
    assert np.min(np.abs(soft)) > 0.02
    yl = align_on_markers(ya, a.status, late, b_status)
    rel = _relative_error(a, ea, b, yl.host_time_s - b.true_s, after_s=1.0)
    assert np.max(np.abs(rel)) < 1.0 / b.settings.rate_hz
    assert yl.model_uncertainty_s < 1.0 / b.settings.rate_hz


def test_shared_counter_of_a_master():
    rng = np.random.default_rng(9)
    s = synth_stream(SynthDevice(drift_ppm=15, duration_s=30, frame_bytes=80), rng)
    # two sensors behind one master: same counters; sensor 2's copy arrives a little later
    counters = {1: s.counter, 2: s.counter}
    receive = {1: s.receive_s + rng.exponential(0.003, s.counter.size), 2: s.receive_s + 0.002}
    master, host = shared_counter_sync(counters, receive, 100.0)
    assert master.method == "shared-counter"
    np.testing.assert_allclose(host[1], host[2])
    err = host[1] - s.true_s
    assert np.std(err) < 1e-4


def test_live_clock_batch_by_batch():
    """The live form unwraps across batches and matches the causal replay of the recording."""
    rng = np.random.default_rng(11)
    s = synth_stream(
        SynthDevice(drift_ppm=-30, duration_s=40, stf_start=STF_WRAP_32 - 100_000), rng
    )
    live = LiveDeviceClock(100.0)
    key = np.floor((s.receive_s - s.receive_s[0]) / 0.25).astype(np.int64)  # as the replay
    cuts = [0, *(np.flatnonzero(np.diff(key)) + 1).tolist(), key.size]
    out = np.concatenate(
        [
            live.update(s.receive_s[lo:hi], sample_time_fine=s.stf[lo:hi])
            for lo, hi in itertools.pairwise(cuts)
        ]
    )
    y = _sync(s)  # its causal_host_time_s replays the same batches
    np.testing.assert_allclose(out, y.causal_host_time_s, atol=1e-9)
    err = out - s.true_s
    assert np.std(err[s.true_s > 10]) < 5e-4
    assert abs(live.drift_ppm + 30) < 10


def test_ml_fit_survives_a_read_of_old_frames_seconds_late():
    """A read that delivers only old frames 5 s late (a stalled link) lies far up the latency
    tail: the maximum-likelihood fit still fits (no fall-back to the hull) and stays close."""
    from devices.timesync.latencyfit import fit_latency_ml

    s = synth_stream(SynthDevice(drift_ppm=35, duration_s=60), np.random.default_rng(1))
    recv, x = s.receive_s.copy(), s.stf / 1e4
    late = np.flatnonzero(recv > 30)[:3]
    recv[late] += 5.0
    r = recv - x
    slope = fit_latency_ml(x, r, recv, slope0=fit_lower_envelope(x, r).slope, period_s=0.01)
    assert slope is not None
    assert abs(slope - (1 / (1 + 35e-6) - 1)) < 2e-6


def test_ml_fit_falls_back_to_the_hull_when_the_host_gets_busier():
    """Half-way through, every read waits 2 ms more on average (exponential): the latency's
    shape changes, which biases the ML fit (about -15 to -30 ppm here) far more than the hull
    fit. The stationarity check sees it and the report says the hull fit was used."""
    rng = np.random.default_rng(3)
    s = synth_stream(SynthDevice(drift_ppm=35, duration_s=60), rng)
    keys, inv = np.unique(s.receive_s, return_inverse=True)
    recv = s.receive_s + np.where(keys > 30, rng.exponential(2e-3, keys.size), 0.0)[inv]
    y = sync_device(recv, counter=s.counter, sample_time_fine=s.stf, rate_hz=100)
    assert y.report().clock_fit == "lsq"
    d = y.device_time_s
    hull = fit_lower_envelope(d, y.receive_s - d, method="lsq")
    assert y.model.segments[0].skew == pytest.approx(1.0 + hull.slope, abs=1e-12)
