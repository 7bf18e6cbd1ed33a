"""core.joint_axes: the analytic Jacobian of the elbow-axes fit against central differences, its
sparsity, and the vectorised heading grid search against the residual it scores.

(Agreement of whole fits with the earlier, numerically differenced implementation on simulated
subjects is a benchmark, bench/bench_joint_axes.py, not a test.)"""

from __future__ import annotations

import numpy as np
import pytest

import core.joint_axes as joint_axes
from core.armsim import ArmModel
from core.functional_calibration import joint_trial
from core.joint_axes import _heading_costs, _initial_heading, _prepare, _rates, fit_elbow_axes

RATE = 100.0


@pytest.fixture(scope="module")
def arm():
    """Two short recordings (20 s and 12 s of eating) of one simulated arm and its true R_SF."""
    model = ArmModel("right", 6, misalignment_deg=30.0)
    e = model.simulate("eating", RATE, 8)
    trials = []
    for lo, hi in ((0, 2000), (3000, 4200)):
        s = slice(lo, hi)
        trials.append(
            joint_trial(e.upper.acc[s], e.upper.gyr[s], e.fore.acc[s], e.fore.gyr[s], RATE)
        )
    return trials, model.upper_rotation, model.fore_rotation


def _problem(monkeypatch, trials, j1, j2, **kw):
    """The residuals, Jacobian and start point ``fit_elbow_axes`` gives its solver."""
    seen = []
    real = joint_axes.least_squares

    def spy(fun, x0, **options):
        seen.append((fun, options["jac"], x0))
        return real(fun, x0, **options)

    monkeypatch.setattr(joint_axes, "least_squares", spy)
    fit_elbow_axes(trials, j1, j2, **kw)
    return seen[0]


def _central_difference(fun, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    cols = [(fun(x + h * e) - fun(x - h * e)) / (2.0 * h) for e in np.eye(x.size)]
    return np.column_stack(cols)


CASES = {
    "both axes, one offset per trial": {},
    "both axes, knots every 5 s": {"knot_s": 5.0},
    "flexion about y_U, knots (sparse)": {"perp": True, "fit_j2": False, "knot_s": 5.0},
    "pronation only, no carrying model": {"fit_j1": False, "carrying_model": False, "knot_s": 7.0},
}


@pytest.mark.parametrize("case", CASES)
def test_analytic_jacobian_equals_central_differences(arm, case: str, monkeypatch) -> None:
    trials, ru, rf = arm
    kw = dict(CASES[case])
    if "sparse" in case:  # these small recordings would be given dense
        monkeypatch.setattr(joint_axes, "DENSE_JACOBIAN_SIZE", 0)
    if kw.pop("perp", False):
        kw["j1_perpendicular_to"] = ru[:, 1]
    residuals, jacobian, x0 = _problem(monkeypatch, trials, ru[:, 0], rf[:, 1], **kw)
    # away from the start (axes tilted, headings off, a carrying rate): every term matters
    x = x0 + 0.05 * np.random.default_rng(1).standard_normal(x0.size)
    jac = jacobian(x)
    analytic = jac.toarray() if hasattr(jac, "toarray") else np.asarray(jac)
    numeric = _central_difference(residuals, x)
    assert analytic.shape == (residuals(x).size, x.size)
    scale = np.abs(numeric).max()
    assert scale > 1.0  # rad/s per rad: the residuals do depend on the parameters
    np.testing.assert_allclose(analytic, numeric, rtol=0, atol=1e-8 * scale)
    # the same sparsity: a heading knot touches only its own trial between its neighbours
    np.testing.assert_array_equal(analytic != 0.0, np.abs(numeric) > 1e-12 * scale)
    # given to the solver dense when small or mostly filled (faster to multiply), else sparse
    small = analytic.size <= joint_axes.DENSE_JACOBIAN_SIZE
    assert hasattr(jac, "toarray") == (not small and (analytic != 0.0).mean() <= 0.5)
    if "sparse" in case:
        assert hasattr(jac, "toarray")


def test_heading_grid_costs_equal_the_residuals_cost(arm) -> None:
    """The grid search scores all offsets at once; each score is the robust cost of ``_rates``'
    ω_rel·n̂ at that constant offset, and the chosen offset minimises it on the fine grid."""
    trials, ru, rf = arm
    p = _prepare(trials[0], np.inf)
    j1, j2 = ru[:, 0], rf[:, 1]
    grid = np.radians(np.arange(-180.0, 180.0, 10.0))
    costs = _heading_costs(p, np.broadcast_to(j1, (grid.size, 3)), j2, grid)
    for g, c in zip(grid, costs, strict=True):  # 36 offsets: a test, not a hot path
        wn = np.abs(_rates(p, j1, j2, np.array([g]))[0])
        assert c == pytest.approx(np.median(wn) + 0.1 * np.mean(wn), rel=1e-12)
    best = _initial_heading(p, j1, j2)
    fine = grid[int(np.argmin(costs))] + np.radians(np.arange(-10.0, 10.5, 1.0))
    fine_costs = _heading_costs(p, np.broadcast_to(j1, (fine.size, 3)), j2, fine)
    assert best == fine[int(np.argmin(fine_costs))]
