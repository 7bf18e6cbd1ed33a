"""core.orientation: analytic cases, online == batch, compiled == NumPy reference, BROAD data."""

from pathlib import Path

import numpy as np
import pytest
import scipy.io
from scipy.spatial.transform import Rotation

from core import _kernels as kern
from core import estimate_orientation
from core._reference import reference_run
from core.constraint import ArmParams, initial_state, run_chunk
from core.errors import InputError
from core.orientation import DEFAULT_PARAMS, OrientationFilter

BROAD = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "broad"
G = np.array([0.0, 0.0, 9.81])


def _simulate(rot0: Rotation, omega: np.ndarray, rate: float):
    """Exact gyro (N, 3) and gravity-only accelerometer for body rates ``omega`` (N, 3)."""
    n = omega.shape[0]
    steps = Rotation.from_rotvec(omega / rate)
    quats = np.empty((n, 4))
    rot = rot0
    for k in range(n):
        if k > 0:
            rot = rot * steps[k]
        quats[k] = rot.as_quat(scalar_first=True)
    truth = Rotation.from_quat(quats, scalar_first=True)
    return truth, truth.inv().apply(G)


def _inclination_err_deg(q_est: np.ndarray, truth: Rotation) -> np.ndarray:
    z_est = Rotation.from_quat(q_est, scalar_first=True).inv().apply([0, 0, 1.0])
    z_true = truth.inv().apply([0, 0, 1.0])
    return np.degrees(np.arccos(np.clip(np.sum(z_est * z_true, axis=1), -1, 1)))


def test_pure_rotation_about_known_axis():
    rate = 100.0
    tilt = Rotation.from_euler("xy", [20, -10], degrees=True)
    omega = np.zeros((301, 3))
    omega[1:, 2] = np.radians(90.0)  # 3 s about the sensor z axis: 270° total
    truth, acc = _simulate(tilt, omega, rate)
    res = estimate_orientation(acc, omega, rate)
    # Rotation from the first to the last estimate equals the true one (heading is relative).
    est = Rotation.from_quat(res.quat, scalar_first=True)
    d_est = est[0].inv() * est[-1]
    d_true = truth[0].inv() * truth[-1]
    assert (d_est.inv() * d_true).magnitude() < np.radians(0.5)
    assert np.max(_inclination_err_deg(res.quat, truth)) < 0.5
    assert np.isclose(np.degrees(d_true.magnitude()), 90.0, atol=1e-6)  # 270° = -90°


def test_still_sensor_recovers_inclination_and_horizontal_gyro_offset():
    rate = 100.0
    n = 6000
    tilt = Rotation.from_euler("x", 30, degrees=True)
    acc = np.tile(tilt.inv().apply(G), (n, 1))
    offset = np.array([0.01, -0.02, 0.0])
    gyr = np.tile(offset, (n, 1))
    res = estimate_orientation(acc, gyr, rate)
    err = _inclination_err_deg(res.quat, Rotation.concatenate([tilt] * n))
    assert err[-1] < 0.1
    # The offset about the sensor axes that are horizontal in the world is observable.
    horiz = tilt.apply(res.gyro_bias[-1])[:2]
    assert np.allclose(horiz, tilt.apply(offset)[:2], atol=2e-3)
    # Heading is not observed: its error variance keeps growing, the inclination's does not.
    head_var = res.error_cov[:, 2, 2]
    assert head_var[-1] > head_var[n // 2] > head_var[10]
    assert res.error_cov[-1, 0, 0] < np.radians(1.0) ** 2


def _random_motion(n=400, rate=100.0, seed=0):
    rng = np.random.default_rng(seed)
    omega = np.cumsum(rng.normal(0, 0.2, (n, 3)), axis=0)
    truth, acc = _simulate(Rotation.from_rotvec(rng.normal(0, 0.4, 3)), omega, rate)
    acc = acc + rng.normal(0, 0.2, acc.shape)
    return acc, omega, truth


def test_online_equals_batch():
    acc, gyr, _ = _random_motion()
    batch = estimate_orientation(acc, gyr, 100.0)
    f = OrientationFilter(100.0)
    steps = [f.update(acc[k], gyr[k]) for k in range(acc.shape[0])]
    assert np.allclose(np.array([s[0] for s in steps]), batch.quat, atol=1e-12)
    assert np.allclose(np.array([s[1] for s in steps]), batch.error_cov, atol=1e-15)
    f2 = OrientationFilter(100.0)
    parts = [f2.update_batch(acc[a:b], gyr[a:b]) for a, b in ((0, 7), (7, 150), (150, 400))]
    assert np.allclose(np.concatenate([p.quat for p in parts]), batch.quat, atol=1e-12)


@pytest.mark.parametrize("model", ["velocity", "markov"])
@pytest.mark.parametrize("method,nc", [(kern.METHOD_NONE, 0), (kern.METHOD_PAPER, 0),
                                       (kern.METHOD_JOINT, 2), (kern.METHOD_JOINT, 4)])  # fmt: skip
def test_compiled_recursion_matches_numpy_reference(model, method, nc):
    a0, g0, _ = _random_motion(n=200, seed=1)
    a1, g1, _ = _random_motion(n=200, seed=2)
    acc, gyr = np.stack([a0, a1]), np.stack([g0, g1])
    p = ArmParams(filter=DEFAULT_PARAMS.replace(model=model))
    prm = p.kernel_params(5.0)
    st = initial_state(acc[0, 0], acc[1, 0], p, nc)
    q0, P0, c0 = st.q.copy(), st.P.copy(), st.carry.copy()
    out = run_chunk(st, acc, gyr, 100.0, prm, method, False)
    rq, rb, radd = reference_run(acc, gyr, 0.01, prm, method, q0, P0, nc, c0)
    assert np.allclose(np.abs(np.sum(out.q * rq, axis=2)), 1.0, atol=1e-12)
    assert np.allclose(out.bias, rb, atol=1e-12)
    if method != kern.METHOD_NONE:
        assert np.allclose(out.adduction, radd, atol=1e-12)


def test_offline_smoother_beats_online_on_noisy_motion():
    acc, gyr, truth = _random_motion(n=1500, seed=3)
    acc = acc + np.random.default_rng(9).normal(0, 1.0, acc.shape)
    on = estimate_orientation(acc, gyr, 100.0)
    off = estimate_orientation(acc, gyr, 100.0, offline=True)
    e_on = np.sqrt(np.mean(_inclination_err_deg(on.quat, truth) ** 2))
    e_off = np.sqrt(np.mean(_inclination_err_deg(off.quat, truth) ** 2))
    assert e_off < e_on
    assert off.error_cov[:, 0, 0].mean() < on.error_cov[:, 0, 0].mean()


def _broad_rmse(name: str, offline: bool) -> float:
    path = BROAD / name
    if not path.exists():
        pytest.skip(f"BROAD trial {path} not found (shared/data must sit beside the repo)")
    m = scipy.io.loadmat(path)
    res = estimate_orientation(m["imu_acc"], m["imu_gyr"], float(m["sampling_rate"][0, 0]),
                               offline=offline)  # fmt: skip
    ref = m["opt_quat"]
    move = m["movement"].ravel().astype(bool) & np.all(np.isfinite(ref), axis=1)
    est = Rotation.from_quat(res.quat[move], scalar_first=True)
    err = (est * Rotation.from_quat(ref[move], scalar_first=True).inv()).as_quat(scalar_first=True)
    incl = 2 * np.arccos(np.clip(np.sqrt(err[:, 0] ** 2 + err[:, 3] ** 2), 0, 1))
    return float(np.degrees(np.sqrt(np.mean(incl**2))))


def test_broad_inclination_rmse_online():
    # measured 0.33° (VQF online 0.30°) and 0.82° (VQF 0.80°)
    assert _broad_rmse("10_undisturbed_slow_translation_A.mat", False) < 0.5
    assert _broad_rmse("06_undisturbed_fast_rotation_A.mat", False) < 1.0


def test_broad_inclination_rmse_offline():
    # measured 0.25° (online 0.33°)
    assert _broad_rmse("10_undisturbed_slow_translation_A.mat", True) < 0.32


@pytest.mark.parametrize(
    "acc,gyr,rate",
    [
        (np.zeros((5, 2)), np.zeros((5, 3)), 100.0),
        (np.zeros((5, 3)), np.zeros((4, 3)), 100.0),
        (np.full((5, 3), np.nan), np.zeros((5, 3)), 100.0),
        (np.zeros((5, 3)), np.zeros((5, 3)), 0.0),
        (np.zeros((5, 3)), np.zeros((5, 3)), "fast"),
        (np.zeros((0, 3)), np.zeros((0, 3)), 100.0),
    ],
)
def test_bad_input_raises_input_error(acc, gyr, rate):
    with pytest.raises(InputError):
        estimate_orientation(acc, gyr, rate)


_REST = np.tile(G, (20, 1))
_BAD_ORIENTATION_ARGS = [
    (("x", np.zeros((20, 3)), 100.0), {}, "acc"),
    ((_REST, [[1.0, 2.0], [3.0]], 100.0), {}, "gyr"),
    ((_REST + 1j, np.zeros((20, 3)), 100.0), {}, "acc"),
    ((_REST, np.zeros((20, 3)), "fast"), {}, "rate_hz"),
    ((_REST, np.zeros((20, 3)), -5.0), {}, "rate_hz"),
    ((_REST, np.zeros((19, 3)), 100.0), {}, "samples"),
    ((_REST, np.full((20, 3), np.nan), 100.0), {}, "non-finite"),
    ((_REST, np.zeros((20, 3)), 100.0), {"params": 5}, "params"),
    ((_REST, np.zeros((20, 3)), 100.0), {"params": ArmParams()}, "params"),
]


@pytest.mark.parametrize(("args", "kw", "what"), _BAD_ORIENTATION_ARGS)
def test_bad_argument_types_raise_input_error(args, kw, what):
    """Whatever the wrong argument, the public entry points raise InputError naming it."""
    with pytest.raises(InputError, match=what):
        estimate_orientation(*args, **kw)


def test_bad_arm_arguments_raise_input_error():
    from core import estimate_arm

    z = np.zeros((20, 3))
    kw = dict(upper_rotation=np.eye(3), fore_rotation=np.eye(3))
    bad = [
        (("x", z, _REST, z, 100.0), kw, "upper arm acc"),
        ((_REST, z, _REST, [["a"] * 3] * 20, 100.0), kw, "forearm gyr"),
        ((_REST, z, _REST[:10], z[:10], 100.0), kw, "samples"),
        ((_REST, z, _REST, z, 0.0), kw, "rate_hz"),
        ((_REST, z, _REST, z, 100.0), {**kw, "params": 5}, "params"),
        ((_REST, z, _REST, z, 100.0), {**kw, "params": DEFAULT_PARAMS}, "params"),
        ((_REST, z, _REST, z, 100.0), {**kw, "method": 5}, "method"),
        ((_REST, z, _REST, z, 100.0), {**kw, "adduction_std_deg": "wide"}, "adduction_std_deg"),
        ((_REST, z, _REST, z, 100.0), {**kw, "upper_rotation": "x"}, "upper_rotation"),
        ((_REST, z, _REST, z, 100.0), {**kw, "side": ["left"]}, "side"),
    ]
    for args, k, what in bad:
        with pytest.raises(InputError, match=what):
            estimate_arm(*args, **k)
    with pytest.raises(InputError, match="params"):
        OrientationFilter(100.0, params=5)


def test_common_heading_gauge_matches_reference_and_caps_the_variance():
    """With a small cap the gauge of the common heading fires on every sample: the compiled
    recursion still matches the NumPy reference, and the common heading's variance ends at the
    cap while the relative heading keeps its own (larger) uncertainty."""
    a0, g0, _ = _random_motion(n=200, seed=4)
    a1, g1, _ = _random_motion(n=200, seed=5)
    acc, gyr = np.stack([a0, a1]), np.stack([g0, g1])
    p = ArmParams(common_heading_cap_deg=0.5)
    prm = p.kernel_params(5.0)
    st = initial_state(acc[0, 0], acc[1, 0], p, 4)
    q0, P0, c0 = st.q.copy(), st.P.copy(), st.carry.copy()
    out = run_chunk(st, acc, gyr, 100.0, prm, kern.METHOD_JOINT, False)
    rq, _rb, radd = reference_run(acc, gyr, 0.01, prm, kern.METHOD_JOINT, q0, P0, 4, c0)
    assert np.allclose(np.abs(np.sum(out.q * rq, axis=2)), 1.0, atol=1e-12)
    assert np.allclose(out.adduction, radd, atol=1e-12)
    common = 0.25 * (st.P[2, 2] + 2 * st.P[2, 10] + st.P[10, 10])
    relative = st.P[2, 2] - 2 * st.P[2, 10] + st.P[10, 10]
    assert common <= np.radians(0.5) ** 2 * (1 + 1e-9)
    assert relative > 4 * common
