"""End to end: two simulated devices recorded into a session, read back exactly.

The recording itself runs on the virtual clock (``tests.recording_helpers.record_loop``: the
simulators, the device code, the recorder and the session writer on one ``VirtualClock``, in
memory), so every frame sent is in the session and every receive time is the simulated delivery,
on any machine. ``armtrack record --sim`` runs as users run it, over real ptys (``realtime``).
"""

import json

import numpy as np
import pytest

from app.cli import main
from app.session.reader import load_session
from app.sim.motion import arm_motion_sources
from tests.recording_helpers import record_loop, run_cli


def check_exact(session, truth, rate_hz, seconds, tick_s=0.001):
    for seg, dev in session.devices.items():
        t = truth[seg]
        sent = t["sent"]
        counters = dev.samples.packet_counter
        assert len(counters) >= rate_hz * seconds
        assert np.all(np.diff(counters) == 1), f"{seg}: counters not contiguous"
        # every frame the simulator sent until the end is in the session, in order (the
        # recorder's last poll comes after the last delivery: nothing is in flight)
        sent_counters = t["counter"][sent]
        assert np.array_equal(counters, sent_counters)
        idx = np.searchsorted(t["counter"], counters)
        assert np.array_equal(dev.samples.acc, t["acc"][idx].astype(np.float32).astype(float))
        assert np.array_equal(dev.samples.gyr, t["gyr"][idx].astype(np.float32).astype(float))
        assert dev.decoded.bad_bytes == 0
        assert np.all(np.isfinite(dev.receive_s))
        # receive times: the simulated delivery (immediate without bursts), seen at the
        # reader's next tick of the virtual clock
        t0 = session.meta["t0_mono_ns"]
        true_s = (t["t_host_ns"][idx] - t0) / 1e9
        latency = dev.receive_s - true_s
        assert latency.min() >= 0 and latency.max() <= tick_s + 1e-6
        part = dev.trial("trial1")
        assert 0 < len(part.samples) <= len(counters)


@pytest.mark.parametrize("rate_hz,tick_s", [(100, 0.001), (1000, 0.004)])
def test_ten_seconds_two_devices_every_frame(tmp_path, rate_hz, tick_s):
    """(The host reads every ``tick_s``: at 1000 Hz every 4 ms, four frames a read.)"""
    motions = arm_motion_sources(side="right", rate_hz=rate_hz, duration_s=10, seed=1)
    session, truth = record_loop(tmp_path, 10.0, rate_hz, motions=motions, tick_s=tick_s)
    assert session.complete and not session.warnings
    check_exact(session, truth, rate_hz, 10.0, tick_s)
    # the two devices moved differently (a real arm, not two copies of one signal)
    a, b = (session.devices[s].samples.acc[:100] for s in ("upper", "forearm"))
    assert not np.allclose(a, b)


@pytest.mark.realtime  # armtrack record --sim: simulated devices over real ptys
def test_cli_record_sim_and_inspect(tmp_path, capsys):
    res = run_cli(
        "record", "--sim", "--duration", "2", "--out", str(tmp_path), "--rate", "100",
        "--sim-motion", "still", "--trial", "pour", "--trial", "drink",
        "--sim-drift-ppm", "-40,35", "--sim-offset-s", "1,3",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    folder = res.stdout.strip().splitlines()[-1]
    assert "Traceback" not in res.stderr
    meta = json.loads((tmp_path / folder.split("/")[-1] / "session.json").read_text())
    assert meta["complete"] and [t["name"] for t in meta["trials"]] == ["pour", "drink"]
    assert {d["segment"] for d in meta["devices"]} == {"upper", "forearm"}
    assert main(["inspect", folder, "--json"]) == 0  # in-process: no second start-up
    s = json.loads(capsys.readouterr().out)
    assert s["complete"] is True
    for d in s["devices"]:
        assert {"id", "segment", "frames", "gaps", "bad_bytes", "sync"} <= set(d)
        assert d["gaps"] == 0 and d["bad_bytes"] == 0 and 350 <= d["frames"] <= 450
    assert [t["name"] for t in s["trials"]] == ["pour", "drink"]
    for t in s["trials"]:
        assert {"name", "start_s", "end_s"} <= set(t) and t["end_s"] - t["start_s"] >= 2.0
    session = load_session(folder)
    for dev in session.devices.values():
        assert np.allclose(dev.samples.acc, [0, 0, 9.81], atol=1e-5)
        pour, drink = dev.trial("pour"), dev.trial("drink")
        assert pour.receive_s.max() < drink.receive_s.min()
        assert len(pour.samples) + len(drink.samples) <= len(dev.samples)
    assert main(["inspect", folder]) == 0
    text = capsys.readouterr().out
    assert "upper" in text and "pour" in text and "NOT COMPLETE" not in text
    assert main(["sessions", str(tmp_path)]) == 0
    listed = capsys.readouterr().out
    assert folder in listed and "complete" in listed and "SIM01" in listed
