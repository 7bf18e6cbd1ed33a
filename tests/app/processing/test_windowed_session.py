"""Processing a simulated session whose task is long enough for several estimation windows
(app.processing.windowed, shortened here to 120 s windows so that the test is quick): the
progress goes window by window (a line per window and estimate), the trial's figures say how
the windows were joined, and the exposure figures equal those of the same trial estimated in
one piece to the report's precision (0.1° elevation, 1°/s velocity, 0.1 % time above)."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from app.processing import windowed
from app.processing.pipeline import ProcessOptions, process_session, run_process
from app.processing.results import read_results
from app.progress import Progress
from tests.recording_helpers import simulate_session


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return simulate_session(tmp_path_factory.mktemp("sim"), 0.1, 5)


def test_process_in_windows_agrees_with_one_piece(session, monkeypatch):
    monkeypatch.setattr(windowed, "WINDOW_S", 120.0)
    monkeypatch.setattr(windowed, "OVERLAP_S", 60.0)
    stream = io.StringIO()
    bar = Progress(1000.0, "armtrack process", stream=stream, long=True)
    run_process(session, ProcessOptions(refine=False), progress=bar)
    lines = stream.getvalue().splitlines()
    assert sum("(constrained, in windows)" in x for x in lines) == 3
    assert sum("(free, in windows)" in x for x in lines) == 3
    ps = read_results(session)
    adl = next(t for t in ps.trials if t.name == "adl")
    assert adl.figures["estimation_windows"] == 3.0
    assert adl.figures["window_unsettled_seams"] == 0.0
    assert adl.figures["window_seam_max_deg_constrained"] < 2.0
    assert adl.figures["constrained_fraction"] > 0.99
    manifest = json.loads((session / "processed" / "manifest.json").read_text())
    assert manifest["files"]  # complete: every file listed with its checksum
    assert adl.constrained.quats["upper_arm"].dtype == np.float64  # the file keeps float64
    held = process_session(session, ProcessOptions(refine=False))
    q = next(t for t in held.trials if t.name == "adl").constrained.quats["upper_arm"]
    assert q.dtype == np.float32  # in memory, a trial estimated in windows is float32
    assert np.array_equal(q.astype(float), adl.constrained.quats["upper_arm"], equal_nan=True)
    monkeypatch.setattr(windowed, "WINDOW_S", 1e9)
    one = process_session(session, ProcessOptions(refine=False))
    ref = next(t for t in one.trials if t.name == "adl")
    assert "estimation_windows" not in ref.figures
    assert ref.constrained.quats["upper_arm"].dtype == np.float64
    e_w, e_1 = ps.exposure["adl"]["trial"], one.exposure["adl"]["trial"]
    # flexion 1°: each window's bank starts again from the prior of the carrying angle, and in
    # the hanging rests (the 10th percentile) the relative heading is not observable, so a window
    # and the one piece may take different ones there; with the anatomical prior (10° valgus in
    # extension) they differ by 0.7° at p10 (0.5° held with the zero-mean prior before it)
    for q, tol in (("upper_arm_elevation_deg", 0.1), ("upper_arm_velocity_deg_s", 1.0),
                   ("elbow_flexion_deg", 1.0)):  # fmt: skip
        for p, v in e_1[q].items():
            assert abs(e_w[q][p] - v) <= tol, (q, p, e_w[q][p], v)
    for a, v in e_1["time_above_deg"].items():
        assert abs(e_w["time_above_deg"][a] - v) <= 0.001, a
    d = np.abs(adl.constrained.angles.flexion - ref.constrained.angles.flexion)
    print("flexion windowed - one piece: max", np.nanmax(d), "deg")
    assert np.nanmax(d) < 1.5  # 1.07° measured (under 1° with the zero-mean carrying prior)
