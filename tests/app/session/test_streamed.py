"""Decoding and time-syncing in bounded memory (app.session.streamed, TrialGrid): the same
streams, clock models, sync reports and warnings as decoding every file whole, also for a damaged
session; signals read again from the raw log when used; a raw log that changed in between is
one clear line."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from app.errors import UserError
from app.session import streamed
from app.session.timeline import TrialGrid, grid_signals, load_session_meta, load_streams
from devices.timesync.resample import grid_usable, resample_imu
from tests.recording_helpers import simulate_session

SEGS = ("upper", "forearm")


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return simulate_session(tmp_path_factory.mktemp("sim"), 0.04, 3)


def _both(folder):
    meta = load_session_meta(folder)
    return load_streams(meta, SEGS), load_streams(meta, SEGS, streamed=False)


def _assert_same(a, b):
    for seg in SEGS:
        x, y = a[seg], b[seg]
        assert isinstance(x.acc, streamed.FrameColumn) and isinstance(y.acc, np.ndarray)
        assert np.array_equal(x.time_s, y.time_s), seg
        for name in ("acc", "gyr", "mag"):
            assert np.array_equal(np.asarray(getattr(x, name)), getattr(y, name)), (seg, name)
        assert (x.quat is None) == (y.quat is None)
        assert x.sync == y.sync, seg
        assert x.warnings == y.warnings, seg
        assert x.rate_hz == y.rate_hz and x.device_id == y.device_id


def test_streamed_streams_equal_whole_decode(session):
    a, b = _both(session)
    _assert_same(a, b)
    assert a["upper"].warnings == []


def test_damaged_session_streams_and_warns_alike(session, tmp_path):
    """A log cut in the middle of a frame and a sidecar with a partial last record: the same
    warnings (each one line saying what and where) and the same samples both ways."""
    folder = tmp_path / session.name
    shutil.copytree(session, folder)
    mtb, times = folder / "upper.mtb", folder / "forearm.times"
    mtb.write_bytes(mtb.read_bytes()[:-1001])
    times.write_bytes(times.read_bytes()[:-5])
    a, b = _both(folder)
    _assert_same(a, b)
    assert any("upper.mtb is truncated" in w for w in a["upper"].warnings)
    assert any("forearm.times: truncated tail" in w for w in a["forearm"].warnings)


def test_frame_column_reads_what_it_is_asked_for(session):
    a, b = _both(session)
    col, ref = a["forearm"].gyr, b["forearm"].gyr
    assert col.shape == ref.shape and col.dtype == np.float64 and len(col) == len(ref)
    part = col[1000:5000]
    assert isinstance(part, streamed.FrameColumn) and part.shape == (4000, 3)
    assert np.array_equal(np.asarray(part), ref[1000:5000])
    idx = np.arange(20, 900, 7)
    assert np.array_equal(col[idx], ref[idx])
    blocks = list(part.blocks(1500))
    assert [x.shape[0] for x in blocks] == [1500, 1500, 1000]
    assert np.array_equal(np.concatenate(blocks), ref[1000:5000])


def test_raw_log_changed_after_the_scan_is_one_line(session, tmp_path):
    folder = tmp_path / session.name
    shutil.copytree(session, folder)
    streams = load_streams(load_session_meta(folder), SEGS)
    mtb = folder / "upper.mtb"
    data = mtb.read_bytes()
    mtb.write_bytes(data[:200] + bytes(len(data) - 200))  # same size, frames gone
    with pytest.raises(UserError, match="changed while it was processed") as exc:
        np.asarray(streams["upper"].acc[-100:])
    assert "\n" not in str(exc.value)


def test_trial_grid_gives_grid_signals_a_piece_at_a_time(session):
    streams = load_streams(load_session_meta(session), SEGS)
    t0 = max(float(s.time_s[0]) for s in streams.values()) + 1.0
    t1 = min(float(s.time_s[-1]) for s in streams.values()) - 1.0
    grid, whole = grid_signals(streams, t0, t1, 100.0)
    tg = TrialGrid(streams, t0, t1, 100.0)
    assert np.array_equal(tg.grid, grid)
    ok = np.ones(grid.size, bool)
    for r in whole.values():
        ok &= r.valid & np.isfinite(r.gyr).all(axis=1) & np.isfinite(r.acc).all(axis=1)
    assert np.array_equal(tg.usable(), ok)
    for a, b in ((0, 700), (3000, 9000), (grid.size - 500, grid.size)):
        part = tg.samples(a, b)
        for seg, r in whole.items():
            assert np.array_equal(part[seg].acc, r.acc[a:b], equal_nan=True)
            assert np.array_equal(part[seg].valid, r.valid[a:b])
            # the rates integrate the same rotation from another first sample: rounding only
            np.testing.assert_allclose(part[seg].gyr, r.gyr[a:b], rtol=0, atol=1e-12)


def test_grid_usable_is_where_resampling_gives_values():
    """From the times alone, with gaps of several lengths and the grid past both ends."""
    rng = np.random.default_rng(7)
    t = np.cumsum(np.full(3000, 0.01) + rng.normal(0, 3e-4, 3000))
    drop = np.zeros(t.size, bool)
    for start, length in ((400, 2), (900, 4), (1500, 3), (2200, 30)):
        drop[start : start + length] = True
    t = t[~drop]
    gyr = rng.normal(size=(t.size, 3))
    grid = np.arange(-0.5, t[-1] + 0.5, 0.01)
    r = resample_imu(t, gyr, grid, acc=gyr, max_gap_samples=3, period_s=0.01)
    expect = r.valid & np.isfinite(r.gyr).all(axis=1) & np.isfinite(r.acc).all(axis=1)
    got = grid_usable(t, grid, max_gap_samples=3, period_s=0.01)
    assert np.array_equal(got, expect) and 0.9 < got.mean() < 1.0


@pytest.mark.parametrize("block", [1, 2, 7, 1000, 1 << 18])
def test_usable_points_found_block_by_block(block):
    """TrialGrid.usable a block at a time equals grid_usable over the whole grid, also with a
    block of one point at the end (whose rate is the step into it)."""
    from app.session.timeline import DeviceStream

    rng = np.random.default_rng(3)
    t = np.cumsum(np.full(5000, 0.01) + rng.normal(0, 3e-4, 5000))
    drop = np.zeros(t.size, bool)
    for start, length in ((400, 2), (999, 5), (2000, 40)):
        drop[start : start + length] = True
    t = t[~drop]
    s = DeviceStream("upper", "u", 100.0, t, None, None, None, None)
    for end in (t[-1], t[-1] - 0.005, t[-1] + 0.3):
        tg = TrialGrid({"upper": s}, t[0] - 0.2, end, 100.0)
        whole = grid_usable(t, tg.grid, max_gap_samples=3, period_s=0.01)
        assert np.array_equal(tg.usable(block), whole), end


def test_other_raw_formats_are_decoded_whole():
    meta = {"devices": [{"segment": "upper", "files": {"mtb": "u.mtb", "times": "u.times"}},
                        {"segment": "forearm", "raw_format": "hid-reports",
                         "files": {"mtb": "f.hid", "times": "f.times"}}]}  # fmt: skip
    assert streamed.can_stream(meta, ("upper",))
    assert not streamed.can_stream(meta, SEGS)


def test_results_not_written_when_the_raw_log_changed_meanwhile(session, tmp_path):
    """The task's signals are read from the raw log while the results are written: a log that
    changed by then is one line, and no results folder (complete-looking or temporary) is left."""
    from app.processing.pipeline import ProcessOptions, process_session
    from app.processing.results import write_results

    folder = tmp_path / session.name
    shutil.copytree(session, folder)
    ps = process_session(folder, ProcessOptions(refine=False))
    mtb = folder / "forearm.mtb"
    mtb.write_bytes(mtb.read_bytes()[: mtb.stat().st_size // 2])
    with pytest.raises(UserError, match="changed while it was processed"):
        write_results(folder, ps)
    assert sorted(p.name for p in folder.iterdir() if "processed" in p.name) == []
