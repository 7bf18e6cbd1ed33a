"""End to end: two simulated MTi devices recorded and put on one clock (issue 4).

The simulators know the true host time of every sample. With drifts of -40 and +35 ppm,
different clock offsets, 16 ms burst delivery (the converter's latency timer, up to 2 ms late
each time) and latency spikes of up to 50 ms, after the first 10 s the two devices must be
aligned to better than 1 ms RMS and 3 ms at worst. The stored sync report must show in
``armtrack inspect --json``.

The recordings run on the virtual clock (``tests.recording_helpers.record_loop``: simulators,
device code, recorder and session writer on one ``VirtualClock``, in-memory links, the host
waking an exponential 0.3 ms late), so the delivery is the simulated one and the same on every
run: over ptys the simulator's thread competed with the machine's load and the latency floor
itself trended, which no receive-time method can tell from drift. Real serial ports are
checked in ``tests/devices/plugins/test_devices_xsens_serial.py`` and
``tests/app/recording/test_recording_e2e.py``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.session.reader import load_session
from app.session.sync import SYNC_FORMAT, compute_session_sync, device_sync, session_sync
from devices.timesync import fit_lower_envelope
from devices.timesync.hwsync import SYNC_IN_MARKER, SYNC_OUT_MARKER
from tests.recording_helpers import record_loop

DRIFT = {"upper": -40.0, "forearm": 35.0}
LOOP = dict(tick_s=0.001, os_delay_ms=0.3)  # record_loop: the host reads every 1 ms, 0.3 ms late
OFFSET = {"upper": 0.5, "forearm": 2.0}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    opts = {
        seg: dict(
            drift_ppm=DRIFT[seg],
            offset_s=OFFSET[seg],
            burst_ms=16,
            spike_prob=0.05,
            spike_max_ms=50,
            burst_jitter_ms=2.0,
        )
        for seg in DRIFT
    }
    return record_loop(tmp_path_factory.mktemp("sync"), 25.0, 100, per_device=opts, **LOOP)


def _truth_times(session, truth, seg, ds):
    """The true session time of each of ``ds``'s frames, matched by device time."""
    t0 = int(session.meta["t0_mono_ns"])
    tr = truth[seg]
    sent = tr["sent"]
    dev_s = tr["device_s"][sent]
    host_s = (tr["t_host_ns"][sent] - t0) / 1e9
    o = np.argsort(dev_s)
    j = np.clip(np.searchsorted(dev_s[o], ds.device_time_s), 0, o.size - 1)
    assert np.max(np.abs(dev_s[o][j] - ds.device_time_s)) < 1e-4  # every frame matched
    return host_s[o][j], np.polyfit(host_s, dev_s, 1)


def test_two_simulated_devices_aligned(recorded):
    session, truth = recorded
    err, true = {}, {}
    for seg, dev in session.devices.items():
        ds = device_sync(dev)
        true[seg], (slope, intercept) = _truth_times(session, truth, seg, ds)
        err[seg] = ds.host_time_s - true[seg]
        rep = ds.report()
        assert rep.segments == 1 and rep.gaps == 0
        assert rep.offset_s == pytest.approx(intercept, abs=2e-3)
        assert abs((slope - 1) * 1e6 - DRIFT[seg]) < 0.01  # the simulator's clock as set
        # the 2 ppm after 60 s criterion is tested in test_devices_sim_loop and measured in
        # bench/bench_timesync.py; here, after 25 s, the report must be honest: the true drift
        # lies within the drift uncertainty it states
        latency = ds.receive_s - true[seg]
        trend_ppm = fit_lower_envelope(true[seg], latency).slope * 1e6
        print(
            f"{seg}: drift {rep.drift_ppm:+.2f} ± {rep.drift_uncertainty_ppm:.2f} ppm "
            f"(true {DRIFT[seg]:+.1f}), latency floor trend {trend_ppm:+.2f} ppm"
        )
        assert abs(rep.drift_ppm - DRIFT[seg]) <= rep.drift_uncertainty_ppm
        # and the bound says something on 25 s (the true drifts are -40 and +35 ppm)
        assert rep.drift_uncertainty_ppm < 200.0
    oa = np.argsort(true["upper"])
    rel = err["forearm"] - np.interp(true["forearm"], true["upper"][oa], err["upper"][oa])
    keep = (true["forearm"] > 10.0) & (true["forearm"] < true["upper"].max())
    rms, worst = np.sqrt(np.mean(rel[keep] ** 2)), np.max(np.abs(rel[keep]))
    print(f"alignment after 10 s: RMS {rms * 1e3:.3f} ms, max {worst * 1e3:.3f} ms")
    assert rms < 1e-3 and worst < 3e-3


def test_inspect_shows_and_stores_the_sync_report(recorded, cli):
    session, _ = recorded
    r = cli("inspect", "--json", session.path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for d in out["devices"]:
        sync = d["sync"]
        assert set(sync) >= {"drift_ppm", "offset_s", "jitter_ms", "alignment_uncertainty_ms"}
        mine = device_sync(session.devices[d["segment"]]).report()
        assert sync["drift_ppm"] == pytest.approx(mine.drift_ppm, abs=1e-3)
        assert sync["offset_s"] == pytest.approx(mine.offset_s, abs=1e-6)
        assert 0 < sync["alignment_uncertainty_ms"] < 3.0
        assert sync["jitter_ms"] > 1.0  # 16 ms bursts
    stored = json.loads((session.path / "session.json").read_text())["sync"]
    assert stored["format"] == SYNC_FORMAT
    assert stored["devices"]["upper"]["drift_ppm"] == out["devices"][0]["sync"]["drift_ppm"]
    # stored, and reused while the raw files are unchanged
    again = session_sync(load_session(session.path))
    assert again["computed_utc"] == stored["computed_utc"] and again == stored
    text = cli("inspect", session.path)
    assert text.returncode == 0 and "drift_ppm" in text.stdout


def test_clock_reset_when_a_device_reboots(tmp_path):
    """The forearm device is unplugged 6 s in and reboots (clock and counter restart at 0):
    its stream gets a second clock segment and stays aligned with the upper arm."""
    opts = {
        seg: dict(drift_ppm=DRIFT[seg], offset_s=OFFSET[seg], burst_ms=16, burst_jitter_ms=2.0)
        for seg in DRIFT
    }
    opts["forearm"]["schedule"] = [(6.0, "reboot", 1.5)]
    session, truth = record_loop(tmp_path, 16.0, 100, per_device=opts, **LOOP)
    t0 = int(session.meta["t0_mono_ns"])
    res = {}
    for seg, dev in session.devices.items():
        ds = device_sync(dev)
        tr = truth[seg]
        dev_s, sent = tr["device_s"], tr["sent"]
        host = (tr["t_host_ns"] - t0) / 1e9
        part = np.concatenate(([0], np.cumsum(np.diff(dev_s) < 0)))  # the simulator's boots
        assert np.array_equal(np.unique(ds.segment), np.unique(part))
        true = np.full(ds.device_time_s.size, np.nan)
        for k in np.unique(ds.segment):
            m, pm = ds.segment == k, (part == k) & sent
            o = np.argsort(dev_s[pm])
            j = np.clip(np.searchsorted(dev_s[pm][o], ds.device_time_s[m]), 0, o.size - 1)
            assert np.max(np.abs(dev_s[pm][o][j] - ds.device_time_s[m])) < 1e-4
            true[m] = host[pm][o][j]
        res[seg] = (true, ds.host_time_s - true)
    assert device_sync(session.devices["forearm"]).report().segments == 2
    (ta, ea), (tb, eb) = res["upper"], res["forearm"]
    oa = np.argsort(ta)
    rel = eb - np.interp(tb, ta[oa], ea[oa])
    keep = tb > 3.0
    rms, worst = np.sqrt(np.mean(rel[keep] ** 2)), np.max(np.abs(rel[keep]))
    print(f"alignment across the reset: RMS {rms * 1e3:.3f} ms, max {worst * 1e3:.3f} ms")
    assert rms < 1e-3 and worst < 3e-3


def test_hardware_sync_markers_from_the_simulators(tmp_path):
    """SyncOut of the upper-arm device wired to SyncIn of the forearm device: the markers
    reach the StatusWord of both recordings and the session report aligns on them."""
    opts = {
        "upper": dict(drift_ppm=-40, offset_s=0.5, burst_ms=16, sync_out_period_s=0.5),
        "forearm": dict(drift_ppm=35, offset_s=2.0, burst_ms=16),
    }

    def during(devs, clock):
        devs["forearm"].simulator.settings.sync_in = devs["upper"].simulator.sync_out_pulses

    session, truth = record_loop(tmp_path, 12.0, 100, per_device=opts, during=during, **LOOP)
    sw = {s: np.asarray(d.samples.status_word) for s, d in session.devices.items()}
    n_out = np.count_nonzero(sw["upper"] & SYNC_OUT_MARKER)
    n_in = np.count_nonzero(sw["forearm"] & SYNC_IN_MARKER)
    assert n_out >= 20 and abs(n_in - n_out) <= 2
    # each SyncIn marker is on the forearm's first sample at or after an upper-arm pulse
    ds_u, ds_f = device_sync(session.devices["upper"]), device_sync(session.devices["forearm"])
    true_u, _ = _truth_times(session, truth, "upper", ds_u)
    true_f, _ = _truth_times(session, truth, "forearm", ds_f)
    pulses = true_u[(sw["upper"] & SYNC_OUT_MARKER) != 0]
    marked = np.sort(true_f[(sw["forearm"] & SYNC_IN_MARKER) != 0])
    k = np.searchsorted(marked, pulses)
    ok = k < marked.size
    lag = marked[k[ok]] - pulses[ok]
    assert np.all(lag >= 0) and np.median(lag) < 0.01
    report = compute_session_sync(session)
    assert report["devices"]["forearm"]["method"] == "markers"
    assert report["devices"]["upper"]["method"] == "envelope"
    assert report["errors"] == {}
