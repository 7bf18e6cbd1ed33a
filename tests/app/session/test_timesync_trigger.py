"""TriggerIn time stamps (issue 4): decoded, sent by the simulator, and used to align exactly.

A device whose SyncIn line is set to TriggerIndication stamps each pulse with its own clock
(MTData2 TriggerIn1, 0x4810). With SyncOut of one device wired to SyncIn of the other, the
stamps map the second device's clock onto the first's timeline through every pulse, instead
of to within a sample from the StatusWord markers.
"""

from __future__ import annotations

import dataclasses
import struct

import numpy as np
import pytest

from app.cli import main
from app.session.sync import (
    compute_session_sync,
    device_sync,
    inertial_frames,
    session_device_syncs,
    trigger_device_times,
)
from devices.timesync.hwsync import SYNC_IN_MARKER, SYNC_OUT_MARKER, align_on_markers
from devices.xbus import XDI, decode_bytes, encode_mtdata2_frames
from devices.xbus.mtdata2 import TRIGGER_DTYPE, decode_packet, encode_packet
from tests.recording_helpers import record_sim

# --- decoding hand-built packets ------------------------------------------------------------


def _frame(*packets: bytes) -> bytes:
    """One MTData2 frame built with struct only: FA FF 36 LEN payload checksum."""
    payload = b"".join(packets)
    body = struct.pack(">BBB", 0xFF, 0x36, len(payload)) + payload
    return b"\xfa" + body + bytes(((-sum(body)) & 0xFF,))


def _pc(n: int) -> bytes:
    return struct.pack(">HBH", 0x1020, 2, n)


def _stf(ticks: int) -> bytes:
    return struct.pack(">HBI", 0x1060, 4, ticks)


def _trig(did: int, line: int, polarity: int, ticks: int, frame: int) -> bytes:
    return struct.pack(">HBBBIH", did, 8, line, polarity, ticks, frame)


def test_trigger_in_packets_decoded():
    first = _frame(
        _pc(7), _stf(1_000_000), _trig(0x4810, 1, 1, 999_950, 7), _trig(0x4830, 3, 2, 999_990, 7)
    )
    third = _frame(_pc(9), _stf(1_000_200), _trig(0x4820, 2, 3, 1_000_101, 0xFFFF))
    data = first + _frame(_pc(8), _stf(1_000_100)) + third
    dec = decode_bytes(data)
    s = dec.devices[0xFF]
    rows, rec = s.records["trigger_in1"]
    assert rows.tolist() == [0]
    assert (int(rec["line"][0]), int(rec["polarity"][0])) == (1, 1)
    assert (int(rec["timestamp"][0]), int(rec["frame_number"][0])) == (999_950, 7)
    rows3, rec3 = s.records["trigger_in3"]
    assert rows3.tolist() == [0] and int(rec3["line"][0]) == 3 and int(rec3["polarity"][0]) == 2
    rows2, rec2 = s.records["trigger_in2"]
    assert rows2.tolist() == [2] and int(rec2["frame_number"][0]) == 0xFFFF
    np.testing.assert_array_equal(s.trigger_time_s(1), [99.995, np.nan, np.nan])
    np.testing.assert_array_equal(s.trigger_time_s(2), [np.nan, np.nan, 100.0101])
    np.testing.assert_array_equal(s.trigger_time_s(3), [99.999, np.nan, np.nan])
    assert "trigger_in1" in dec.summary()["mtdata2"]["FF"]["fields"]
    assert dec.bad_packets == 0 and s.extras == []  # structured now, not raw bytes


@pytest.mark.parametrize("wrap", [1 << 32, 864_000_000])
def test_trigger_time_unwrapped_across_the_sample_time_wrap(wrap):
    """Stamped just before SampleTimeFine wraps, reported in the first frame after it: the
    time stays on the unwrapped clock of the samples (2^32, or one day on MTi 10/100)."""
    data = _frame(_pc(1), _stf(wrap - 100)) + _frame(
        _pc(2), _stf(20), _trig(0x4810, 1, 1, wrap - 30, 2)
    )
    s = decode_bytes(data).devices[0xFF]
    assert s.sample_time_fine.tolist() == [wrap - 100, wrap + 20]
    assert s.trigger_time_s(1)[1] == pytest.approx((wrap - 30) / 1e4, abs=1e-9)


def test_trigger_packet_of_the_wrong_size_counted_not_decoded():
    bad = struct.pack(">HBBBIB", 0x4810, 7, 1, 1, 5, 0)  # 7 bytes instead of 8
    dec = decode_bytes(_frame(_pc(1), _stf(100), bad))
    assert dec.bad_packets == 1 and "trigger_in1" not in dec.devices[0xFF].records
    assert np.isnan(dec.devices[0xFF].trigger_time_s(1)).all()


def test_trigger_encoders_match_struct_bytes():
    want = _trig(0x4810, 1, 1, 123_456_789, 42)
    assert encode_packet(XDI.TriggerIn1, (1, 1, 123_456_789, 42)) == want
    rec = decode_packet(XDI.TriggerIn1, want[3:])
    assert (int(rec["timestamp"]), int(rec["frame_number"])) == (123_456_789, 42)
    trig = np.array([(1, 1, 123_456_789, 42), (1, 2, 7, 43)], dtype=TRIGGER_DTYPE)
    frames = encode_mtdata2_frames({"packet_counter": np.array([42, 43]), "trigger_in1": trig})
    assert frames == _frame(_pc(42), want) + _frame(_pc(43), _trig(0x4810, 1, 2, 7, 43))


def test_decode_exports_trigger_times(tmp_path, capsys):
    src = tmp_path / "trig.bin"
    src.write_bytes(
        _frame(_pc(1), _stf(50_000)) + _frame(_pc(2), _stf(50_100), _trig(0x4810, 1, 1, 50_037, 2))
    )
    csv, npz = tmp_path / "out.csv", tmp_path / "out.npz"
    assert main(["decode", str(src), "--csv", str(csv), "--npz", str(npz)]) == 0, (
        capsys.readouterr()
    )
    head, *rows = (line.split(",") for line in csv.read_text().splitlines())
    col = head.index("trigger_in1_s")
    assert rows[0][col] == "nan" and float(rows[1][col]) == pytest.approx(5.0037, abs=1e-12)
    with np.load(npz) as z:
        np.testing.assert_array_equal(z["FF_trigger_in1_s"], [np.nan, 5.0037])


# --- the simulators over ptys, SyncOut -> SyncIn wired -------------------------------------

DRIFT = {"upper": -40.0, "forearm": 35.0}
EXTRA_LATENCY_S = 0.008  # a forearm link 8 ms slower than the upper arm's (USB vs serial, ...)


@pytest.fixture(scope="module")
def wired(tmp_path_factory):
    opts = {
        "upper": dict(drift_ppm=DRIFT["upper"], offset_s=0.5, burst_ms=16, spike_prob=0.05),
        "forearm": dict(drift_ppm=DRIFT["forearm"], offset_s=2.0, burst_ms=16, spike_prob=0.05),
    }

    def cable(devs):
        devs["forearm"].simulator.settings.sync_in = devs["upper"].simulator.sync_out_pulses

    return record_sim(
        tmp_path_factory.mktemp("trigger"),
        12.0,
        100,
        per_device=opts,
        during=cable,
        sync={"upper": "out", "forearm": "in"},
    )


def _true_host(session, truth, seg, ds):
    """True session time of each of ``ds``'s frames (matched by device time), and the fit
    device time = a + b * host time of the simulator's clock."""
    t0 = int(session.meta["t0_mono_ns"])
    tr = truth[seg]
    dev_s, host_s = tr["device_s"][tr["sent"]], (tr["t_host_ns"][tr["sent"]] - t0) / 1e9
    o = np.argsort(dev_s)
    j = np.clip(np.searchsorted(dev_s[o], ds.device_time_s), 0, o.size - 1)
    assert np.max(np.abs(dev_s[o][j] - ds.device_time_s)) < 1e-4
    return host_s[o][j], np.polyfit(host_s, dev_s, 1)


def _alignment_error(true_u, err_u, true_f, err_f):
    """Forearm error relative to the upper arm's at the same true instant (s)."""
    oa = np.argsort(true_u)
    rel = err_f - np.interp(true_f, true_u[oa], err_u[oa])
    return rel[(true_f > true_u.min()) & (true_f < true_u.max())]


@pytest.mark.realtime  # the wired simulators over ptys
def test_simulator_sends_the_pulse_device_time(wired):
    session, truth = wired
    up, fa = session.devices["upper"], session.devices["forearm"]
    assert "trigger_in1" not in up.samples.records  # the SyncOut side stamps nothing
    rows, rec = fa.samples.records["trigger_in1"]
    sw_f = np.asarray(fa.samples.status_word)
    assert np.all(sw_f[rows] & SYNC_IN_MARKER)  # in the frame the SyncIn marker is on
    assert np.count_nonzero(sw_f & SYNC_IN_MARKER) == rows.size
    assert np.all(rec["frame_number"] == fa.samples.packet_counter_raw[rows])
    assert np.all(rec["line"] == 1) and np.all(rec["polarity"] == 1)  # rising edge, as set
    ds_u, ds_f = device_sync(up), device_sync(fa)
    true_u, _ = _true_host(session, truth, "upper", ds_u)
    _, (b, a) = _true_host(session, truth, "forearm", ds_f)
    idx_u, _ = inertial_frames(up)
    pulses = true_u[(np.asarray(up.samples.status_word)[idx_u] & SYNC_OUT_MARKER) != 0]
    assert pulses.size >= 18 and abs(pulses.size - rows.size) <= 2
    # each stamp is the forearm clock's reading at a pulse, floored to its 0.1 ms tick
    stamps = fa.samples.trigger_time_s(1)[rows]
    truth_dev = a + b * pulses
    k = np.clip(np.searchsorted(truth_dev, stamps), 1, truth_dev.size - 1)
    k = np.where(np.abs(truth_dev[k - 1] - stamps) < np.abs(truth_dev[k] - stamps), k - 1, k)
    lag = truth_dev[k] - stamps
    print(f"stamp below the true device time by {lag.min() * 1e6:.1f}..{lag.max() * 1e6:.1f} us")
    assert np.all(lag > -2e-6) and np.all(lag < 1e-4 + 2e-6)


@pytest.mark.realtime  # the wired simulators over ptys
def test_trigger_alignment_beats_markers(wired):
    """Against the simulators' truth: the forearm mapped through its trigger stamps is aligned
    with the upper arm to a fraction of the 0.1 ms tick, also when its link has 8 ms more
    latency than the upper arm's (which no receive time shows). The markers only bound each
    pulse to one sample period (10 ms); how close they come in one recording depends on the
    phase between the two devices' sample grids, which is random here (the simulators boot a
    few ms apart) as in a real pair, so they are held to their bound, not to a ratio."""
    session, truth = wired
    report = compute_session_sync(session)
    assert report["errors"] == {}
    assert report["devices"]["forearm"]["method"] == "trigger"
    assert report["devices"]["upper"]["method"] == "envelope"
    syncs, _ = session_device_syncs(session)
    ds_u = syncs["upper"]
    true_u, _ = _true_host(session, truth, "upper", ds_u)
    err_u = ds_u.host_time_s - true_u
    idx_u, _ = inertial_frames(session.devices["upper"])
    st_u = np.asarray(session.devices["upper"].samples.status_word)[idx_u]
    results = {}
    for late in (0.0, EXTRA_LATENCY_S):
        fa = session.devices["forearm"]
        fa = dataclasses.replace(fa, receive_s=fa.receive_s + late)
        ds_f = device_sync(fa)
        true_f, _ = _true_host(session, truth, "forearm", ds_f)
        idx_f, _ = inertial_frames(fa)
        st_f = np.asarray(fa.samples.status_word)[idx_f]
        ways = {
            "envelope": ds_f,
            "markers": align_on_markers(ds_u, st_u, ds_f, st_f),
            "trigger": align_on_markers(
                ds_u, st_u, ds_f, st_f, other_trigger_device_s=trigger_device_times(fa, ds_f)
            ),
        }
        for name, ds in ways.items():
            rel = _alignment_error(true_u, err_u, true_f, ds.host_time_s - true_f)
            rms, worst = float(np.sqrt(np.mean(rel**2))), float(np.max(np.abs(rel)))
            results[late, name] = (rms, worst)
            print(f"+{late * 1e3:.0f} ms link, {name:8s}: RMS {rms * 1e3:.3f} ms, "
                  f"max {worst * 1e3:.3f} ms")  # fmt: skip
        assert ways["trigger"].method == "trigger" and ways["markers"].method == "markers"
    rms_t, worst_t = results[0.0, "trigger"]
    late_t = results[EXTRA_LATENCY_S, "trigger"]
    assert late_t == pytest.approx((rms_t, worst_t), abs=1e-6)  # blind to the link latency
    assert rms_t < 0.1e-3 and worst_t < 0.3e-3
    for late in (0.0, EXTRA_LATENCY_S):
        assert results[late, "markers"][1] < 1.0 / 100 + 0.3e-3  # one sample + the envelope's
    assert results[EXTRA_LATENCY_S, "envelope"][0] > 5e-3  # the latency the stamps remove
    # the report's alignment uncertainty between the pair is the stamp's tick (uniform, RMS
    # 0.1 ms/√12), not the reference's model error counted twice; it covers what was measured
    for seg in ("upper", "forearm"):
        unc_ms = report["devices"][seg]["alignment_uncertainty_ms"]
        assert unc_ms == pytest.approx(0.1 / np.sqrt(12), abs=1e-3)
        assert unc_ms > rms_t * 1e3


@pytest.mark.realtime  # the wired simulators over ptys
def test_stamps_that_do_not_fit_fall_back_to_the_markers(wired):
    """Stamps in another unit than assumed (here milliseconds instead of 0.1 ms ticks) lie far
    from the frames that report them: they are not used, the markers are."""
    session, _ = wired
    fa = session.devices["forearm"]
    rows, rec = fa.samples.records["trigger_in1"]
    rec = rec.copy()
    rec["timestamp"] //= 10
    smp = dataclasses.replace(
        fa.samples, records={**fa.samples.records, "trigger_in1": (rows, rec)}
    )
    other = dataclasses.replace(
        session, devices={**session.devices, "forearm": dataclasses.replace(fa, samples=smp)}
    )
    assert trigger_device_times(other.devices["forearm"], device_sync(fa)).size == 0
    report = compute_session_sync(other)
    assert report["errors"] == {} and report["devices"]["forearm"]["method"] == "markers"


@pytest.mark.realtime  # the wired simulators over ptys
def test_streamed_decode_aligns_alike(wired):
    """``load_streams`` in bounded memory (app.session.streamed: compact frames, the hardware
    alignment on them) gives the streams and reports of the whole decode."""
    from app.session.timeline import load_session_meta, load_streams

    session, _ = wired
    meta = load_session_meta(session.path)
    a = load_streams(meta, ("upper", "forearm"))
    b = load_streams(meta, ("upper", "forearm"), streamed=False)
    assert b["forearm"].sync.method == "trigger"
    for seg in ("upper", "forearm"):
        assert np.array_equal(a[seg].time_s, b[seg].time_s), seg
        assert np.array_equal(np.asarray(a[seg].gyr), b[seg].gyr), seg
        assert a[seg].sync == b[seg].sync and a[seg].warnings == b[seg].warnings, seg
