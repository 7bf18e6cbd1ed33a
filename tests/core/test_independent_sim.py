"""Regression on two subjects of an independent arm simulator (../shared/data/independent-sim/,
written apart from core.armsim; its other subjects are kept for evaluation and never seen here).

Relative orientation error of the forearm to the upper arm (RMS from 10 s on, every sample, true
R_SF, √R 10°) of ``core.estimate_arm(method="joint")``. The bounds are the figures measured with
the anatomical prior of the carrying angle (``ArmParams.carry_init_deg`` / ``carry_flexed_deg``)
plus 10 %; with the zero-mean prior before it they were 2.63 / 1.02, 3.67 / 2.13, 3.17 / 1.24 and
3.34 / 1.43 (online / offline; subject 0 eating, morning, subject 3 eating, morning), and in the
release before the heading bank 42.5° / 34.9° on subject 0 eating, 48.6° / 102.6° on subject 3
eating, 20.9° / 5.7° and 24.2° / 4.9° on morning (from 1 s on). The issue's targets are 8° online
and 6° offline for every trial.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core import estimate_arm
from core.kinematics import relative_orientation_error_deg

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "independent-sim"

# (subject, task, offline): measured RMS (deg)
MEASURED = {
    (0, "eating", False): 2.43,
    (0, "eating", True): 0.98,
    (0, "morning", False): 3.47,
    (0, "morning", True): 2.06,
    (3, "eating", False): 3.01,
    (3, "eating", True): 1.07,
    (3, "morning", False): 3.47,
    (3, "morning", True): 1.40,
}


@pytest.mark.parametrize(("subject", "task", "offline"), sorted(MEASURED))
def test_joint_on_the_independent_simulator(subject, task, offline):
    path = DATA / f"subject{subject}.npz"
    if not path.exists():
        pytest.skip(f"independent-sim data not found at {path} (shared/ must sit beside the repo)")
    d = np.load(path)

    def g(k):
        return d[f"{task}/{k}"]

    rate = float(g("rate_hz"))
    r = estimate_arm(g("acc_u"), g("gyr_u"), g("acc_f"), g("gyr_f"), rate,
                     upper_rotation=g("R_SF_u"), fore_rotation=g("R_SF_f"), method="joint",
                     adduction_std_deg=10.0, offline=offline)  # fmt: skip
    err = relative_orientation_error_deg(r.upper_quat, r.fore_quat, g("q_gu"), g("q_gf"))
    e = err[int(10 * rate) :]
    assert np.all(np.isfinite(e))
    rms = float(np.sqrt(np.mean(e**2)))
    assert rms <= 1.1 * MEASURED[subject, task, offline], rms
    assert rms <= (6.0 if offline else 8.0)
