"""Functional estimation of the elbow's two axes from the angular rates of both IMUs.

The elbow is modelled as a joint with two nearly perpendicular axes (the model of
``core.kinematics`` and of both arm simulators): the forearm turns relative to the upper arm by
flexion about the axis j1 = x_U, fixed in the upper arm, then by the carrying angle about the
floating axis n = x_U × y_F, then by pronation about j2 = y_F, fixed in the forearm. Then the
forearm's angular velocity relative to the upper arm is

    ω_rel = ḟ x_U − γ̇ n̂ + ṗ y_F,        n̂ = (x_U × y_F) / |x_U × y_F|,

so ω_rel · n̂ = −γ̇: the relative angular velocity lies in the span of the two axes except for
the change of the carrying angle γ (Müller, Bégin, Schauer & Seel 2017, IEEE JBHI 22(1):
"Alignment-free, self-calibrating elbow angles measurement using inertial sensors"; Laidig,
Weygers & Seel 2022, Sensors 22:9850, "Self-calibrating magnetometer-free inertial motion
tracking of 2-DoF joints", its rotation constraint). The carrying angle is not constant on a real
arm: it changes with flexion and with pronation (and slowly at random), so the residual here
carries a model of its rate, γ̇ ≈ c_f ḟ + c_p ṗ, with c_f, c_p fitted:

    r(t) = ω_rel · n̂ + c_f ḟ + c_p ṗ,

ḟ and ṗ being the components of ω_rel along x_U and y_F (the two axes are not orthogonal when
γ ≠ 0: ḟ = (ω·x − s ω·y)/(1 − s²), ṗ = (ω·y − s ω·x)/(1 − s²), s = x·y). Without the model,
a carrying angle that follows flexion tilts the fitted flexion axis by several degrees.

Relative orientation. The residual needs both axes and both angular rates in one frame. As in
Laidig et al. (2022), each IMU's orientation comes from its own 6D filter (gyroscope and
accelerometer, ``core.orientation``): inclination is observed, heading is not, so the two
orientations differ by an unknown rotation δ about the vertical. δ is estimated with the axes:
constant over a short recording, piecewise linear in time (knots every ``knot_s`` seconds) over
a long one, since the two headings drift apart slowly.

Everything is solved by robust least squares (``scipy.optimize.least_squares``, soft-L1 loss,
the Jacobian analytic: ``_rates_jac``, sparse where the heading knots make it so, so one
iteration costs about two evaluations of the residual, linear in the recordings' length)
on angular rates low-passed at 10 Hz and decimated to 25 Hz. (Laidig's implementation uses
5 Hz; on core.armsim's fast oscillations, e.g. tooth brushing, that biased the flexion axis by
0.5°.) Axes are parametrised by two tangent angles around their starting values (the eqs. 2–5
calibration), which also fixes their signs. The flexion axis can be kept perpendicular to a
given direction (the upper arm's long axis y_U, which only the endo/exorotation tells): then
only its azimuth about y_U is estimated, the direction the eqs. 2–5 calibration gets wrong when
the abduction plane is off.

Uncertainty: the Gauss-Newton covariance σ²(JᵀJ)⁻¹ of the robust fit, inflated by the
residuals' correlation time (samples are not independent: the carrying angle drifts smoothly),
gives each axis a standard deviation (deg, RMS over its two tangent directions). Excitation: the
flexion and pronation each axis needs, as the RMS rate (°/s) and the path (° turned in total)
during the recording, and the condition number of the axis block of JᵀJ.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.optimize import least_squares
from scipy.signal import butter, sosfiltfilt
from scipy.spatial.transform import Rotation

from core.errors import InputError

__all__ = ["AxisFit", "JointTrial", "fit_elbow_axes", "tangent_basis"]

#: angular rates are low-passed at this frequency (Hz) and decimated to ``FIT_RATE_HZ``
CUTOFF_HZ = 10.0
FIT_RATE_HZ = 25.0
#: samples whose relative rate is below this (rad/s) carry no information and are left out
MIN_RATE = np.radians(5.0)
#: lag window (s) of the Newey-West covariance of the scores
HAC_S = 3.0
#: Jacobians of at most this many entries are given to the solver dense (faster to multiply)
DENSE_JACOBIAN_SIZE = 200_000


@dataclass(frozen=True)
class JointTrial:
    """One recording of both IMUs (N samples at ``rate_hz``): 6D orientations (sensor -> global,
    [w, x, y, z], global z up, heading of each arbitrary) and bias-free angular rates (rad/s,
    sensor coordinates)."""

    q_upper: np.ndarray
    q_fore: np.ndarray
    gyr_upper: np.ndarray
    gyr_fore: np.ndarray
    rate_hz: float
    name: str = ""


@dataclass(frozen=True)
class AxisFit:
    """Result of :func:`fit_elbow_axes`.

    j1: (3,) unit flexion axis x_U in upper-arm sensor coordinates; j2: (3,) unit pronation axis
    y_F in forearm sensor coordinates. ``*_std_deg``: 1σ direction uncertainty (deg).
    ``carrying_rate``: (c_f, c_p), rad of carrying angle per rad of flexion / pronation.
    ``heading_deg``: per trial, the heading offset δ (deg) at its knots.
    ``excitation``: per axis the RMS rate (°/s) and the total path (°) of flexion / pronation.
    ``condition``: condition number of the (scaled) axis block of JᵀJ.
    """

    j1: np.ndarray
    j2: np.ndarray
    j1_std_deg: float
    j2_std_deg: float
    carrying_rate: tuple[float, float]
    heading_deg: list[np.ndarray]
    residual_dps: float  # robust RMS of the residual (°/s)
    samples: int
    flexion_rms_dps: float
    pronation_rms_dps: float
    flexion_path_deg: float
    pronation_path_deg: float
    condition: float
    correlation_samples: float  # inflation of the covariance for correlated residuals
    cov: np.ndarray = field(repr=False)  # covariance of the axis tangent angles (rad²)

    def as_dict(self) -> dict[str, float]:
        return {
            "j1_std_deg": round(self.j1_std_deg, 3),
            "j2_std_deg": round(self.j2_std_deg, 3),
            "carrying_rate_flexion": round(self.carrying_rate[0], 4),
            "carrying_rate_pronation": round(self.carrying_rate[1], 4),
            "residual_dps": round(self.residual_dps, 3),
            "flexion_rms_dps": round(self.flexion_rms_dps, 2),
            "pronation_rms_dps": round(self.pronation_rms_dps, 2),
            "flexion_path_deg": round(self.flexion_path_deg, 1),
            "pronation_path_deg": round(self.pronation_path_deg, 1),
            "condition": round(self.condition, 1),
        }


def tangent_basis(j: np.ndarray) -> np.ndarray:
    """(2, 3): two unit vectors perpendicular to the unit vector j and to each other."""
    j = np.asarray(j, dtype=np.float64)
    a = np.eye(3)[int(np.argmin(np.abs(j)))]
    t1 = np.cross(j, a)
    t1 /= np.linalg.norm(t1)
    return np.stack([t1, np.cross(j, t1)])


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-9:
        raise InputError("joint axis: expected a non-zero finite vector")
    return v / n


@dataclass
class _Prepared:
    rot_u: np.ndarray  # (M, 3, 3) upper sensor -> global
    rot_f: np.ndarray  # (M, 3, 3) forearm sensor -> global (own heading)
    w_u: np.ndarray  # (M, 3) upper rate, global
    w_f: np.ndarray  # (M, 3) forearm rate, global (own heading)
    t: np.ndarray  # (M,) s
    knots: np.ndarray  # (K,) s
    dt: float
    lo: np.ndarray  # (M,) index of the knot at or before each sample (heading interpolation)
    frac: np.ndarray  # (M,) weight of knot lo + 1 (1 − frac that of knot lo); 0 when K = 1


def _prepare(tr: JointTrial, knot_s: float) -> _Prepared:
    rate = float(tr.rate_hz)
    arrays = [np.asarray(a, dtype=np.float64) for a in (tr.q_upper, tr.q_fore)]
    rates = [np.asarray(a, dtype=np.float64) for a in (tr.gyr_upper, tr.gyr_fore)]
    n = rates[0].shape[0]
    for a, w in zip(arrays, rates, strict=True):
        if a.shape != (n, 4) or w.shape != (n, 3):
            raise InputError(
                f"joint axes{' ' + tr.name if tr.name else ''}: expected (N, 4) quaternions and "
                f"(N, 3) rates of the same N, got {a.shape} and {w.shape}"
            )
        if not (np.isfinite(a).all() and np.isfinite(w).all()):
            raise InputError(f"joint axes {tr.name}: NaN or infinite samples")
    if rate > 2.2 * CUTOFF_HZ and n > 12:
        sos = butter(2, CUTOFF_HZ / (0.5 * rate), output="sos")
        rates = [sosfiltfilt(sos, w, axis=0) for w in rates]
    step = max(1, round(rate / FIT_RATE_HZ))
    idx = np.arange(0, n, step)
    rot = [Rotation.from_quat(q[idx], scalar_first=True).as_matrix() for q in arrays]
    w_g = [np.einsum("nij,nj->ni", r, w[idx]) for r, w in zip(rot, rates, strict=True)]
    t = idx / rate
    dur = t[-1] if t.size else 0.0
    k = max(1, int(np.ceil(dur / knot_s)) + 1) if np.isfinite(knot_s) and knot_s > 0 else 1
    knots = np.linspace(0.0, dur, k) if k > 1 else np.zeros(1)
    if k > 1:  # np.interp's weights: sample t lies between knots lo and lo + 1
        lo = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, k - 2)
        frac = (t - knots[lo]) / (knots[lo + 1] - knots[lo])
    else:
        lo, frac = np.zeros(t.size, dtype=np.intp), np.zeros(t.size)
    return _Prepared(rot[0], rot[1], w_g[0], w_g[1], t, knots, step / rate, lo, frac)


def _heading(p: _Prepared, d: np.ndarray) -> np.ndarray:
    if d.size == 1:
        return np.full(p.t.size, d[0])
    return np.interp(p.t, p.knots, d)


def _rz_apply(delta: np.ndarray, v: np.ndarray) -> np.ndarray:
    c, s = np.cos(delta), np.sin(delta)
    return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]])


@dataclass
class _Terms:
    """The residual's terms per sample (global frame): a = R_U j1, b = Rz(δ) R_F j2,
    wr = Rz(δ) ω_F, w = ω_rel = wr − ω_U, |a × b|, n̂, s = a·b, w·a, w·b, den = 1 − s²
    (clamped), ḟ, ṗ, ω_rel·n̂."""

    hd: np.ndarray
    a: np.ndarray
    b: np.ndarray
    wr: np.ndarray
    w: np.ndarray
    nn: np.ndarray
    nhat: np.ndarray
    s: np.ndarray
    wa: np.ndarray
    wb: np.ndarray
    den: np.ndarray
    fdot: np.ndarray
    pdot: np.ndarray
    wn: np.ndarray


def _terms(p: _Prepared, j1: np.ndarray, j2: np.ndarray, delta: np.ndarray) -> _Terms:
    hd = _heading(p, delta)
    a = p.rot_u @ j1
    b = _rz_apply(hd, p.rot_f @ j2)
    wr = _rz_apply(hd, p.w_f)
    w = wr - p.w_u
    nrm = np.cross(a, b)
    nn = np.linalg.norm(nrm, axis=1)
    nhat = nrm / np.maximum(nn, 1e-9)[:, None]
    s = np.einsum("ij,ij->i", a, b)
    wa = np.einsum("ij,ij->i", w, a)
    wb = np.einsum("ij,ij->i", w, b)
    den = np.maximum(1.0 - s * s, 1e-6)
    fdot = (wa - s * wb) / den
    pdot = (wb - s * wa) / den
    wn = np.einsum("ij,ij->i", w, nhat)
    return _Terms(hd, a, b, wr, w, nn, nhat, s, wa, wb, den, fdot, pdot, wn)


def _rates(p: _Prepared, j1: np.ndarray, j2: np.ndarray, delta: np.ndarray):
    """Per sample: ω_rel·n̂, ḟ, ṗ (rad/s) and |ω_rel| for axes j1 (upper), j2 (fore)."""
    t = _terms(p, j1, j2, delta)
    return t.wn, t.fdot, t.pdot, np.linalg.norm(t.w, axis=1)


def _rates_jac(
    p: _Prepared,
    j1: np.ndarray,
    j2: np.ndarray,
    delta: np.ndarray,
    d1: np.ndarray,
    d2: np.ndarray,
    c: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Derivatives of the residual r = ω_rel·n̂ + c_f ḟ + c_p ṗ of ``_rates`` (the same terms,
    differentiated by the chain rule; vectorised over the M samples).

    With the terms of ``_Terms``, the residual's gradients by a, b and w are (q = ∂(ω_rel·n̂)/∂n
    for n = a × b: the part of w perpendicular to n̂ over |n|; the clamps of ``_terms`` give
    zero or constant derivatives):

        ∂r/∂a = α w + σ b + b × q,   ∂r/∂b = β w + σ a + q × a,   ∂r/∂w = n̂ + α a + β b,
        α = (c_f − c_p s)/den,   β = (c_p − c_f s)/den,
        σ = −(c_f wb + c_p wa)/den + 2s (c_f ḟ + c_p ṗ)/den.

    d1 (3, n1), d2 (3, n2): derivatives of j1 and j2 by their tangent parameters. Returns
    dr/d(j1 parameters) (M, n1), dr/d(j2 parameters) (M, n2), dr/dδ at each sample (M,) (rad/s
    per rad) and ḟ, ṗ (M, 2), which are dr/dc_f and dr/dc_p."""
    t = _terms(p, j1, j2, delta)
    a, b, w, nn, nhat, s, den = t.a, t.b, t.w, t.nn, t.nhat, t.s, t.den
    alpha = ((c[0] - c[1] * s) / den)[:, None]
    beta = ((c[1] - c[0] * s) / den)[:, None]
    sig = -(c[0] * t.wb + c[1] * t.wa) / den
    sig = sig + np.where(1.0 - s * s > 1e-6, 2.0 * s * (c[0] * t.fdot + c[1] * t.pdot) / den, 0.0)
    sig = sig[:, None]
    q = np.where((nn > 1e-9)[:, None], w - nhat * t.wn[:, None], w) / np.maximum(nn, 1e-9)[:, None]
    g_a = alpha * w + sig * b + np.cross(b, q)
    g_b = beta * w + sig * a + np.cross(q, a)
    g_w = nhat + alpha * a + beta * b
    # a = R_U j1: dr/dj1 = R_Uᵀ g_a; b = Rz(δ) R_F j2: dr/dj2 = R_Fᵀ Rz(−δ) g_b;
    # d/dδ Rz(δ) v = z × Rz(δ) v for b and w
    dj1 = np.einsum("nji,nj->ni", p.rot_u, g_a) @ d1
    dj2 = np.einsum("nji,nj->ni", p.rot_f, _rz_apply(-t.hd, g_b)) @ d2
    wr = t.wr
    dh = g_b[:, 1] * b[:, 0] - g_b[:, 0] * b[:, 1] + g_w[:, 1] * wr[:, 0] - g_w[:, 0] * wr[:, 1]
    return dj1, dj2, dh, np.column_stack([t.fdot, t.pdot])


def _unit_jac(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(3, n): derivative of v / |v| along the rows of t (n, 3)."""
    n = np.linalg.norm(v)
    j = v / n
    return ((np.eye(3) - np.outer(j, j)) / n) @ t.T


def _start_pose_flexion_axis(p: _Prepared, j2: np.ndarray, delta: float) -> np.ndarray:
    """Flexion axis (upper sensor coordinates) if the recording starts with the upper arm
    vertical (y_U up) and the elbow flexed: x_U ∝ y_U × y_F (exact at 90° flexion)."""
    b0 = _rz_apply(np.array([delta]), (p.rot_f[0] @ j2)[None, :])[0]
    x = np.cross([0.0, 0.0, 1.0], b0)
    nx = np.linalg.norm(x)
    x = x / nx if nx > 1e-6 else np.array([1.0, 0.0, 0.0])
    return p.rot_u[0].T @ x


def _rz_grid(delta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(G, M, 3): the vectors v (M, 3) turned about z by each angle of delta (G,)."""
    c, s = np.cos(delta)[:, None], np.sin(delta)[:, None]
    z = np.broadcast_to(v[:, 2], (delta.size, v.shape[0]))
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], z], axis=-1)


def _heading_costs(p: _Prepared, j1s: np.ndarray, j2: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Robust cost median|r| + 0.1 mean|r| of r = ω_rel·n̂ (``_rates``' first output, the same
    operations) for each constant heading offset in ``grid`` (G,) with flexion axes j1s (G, 3),
    all offsets at once (in chunks of about 2·10⁶ values, so memory stays bounded)."""
    bf = p.rot_f @ j2
    out = np.empty(grid.size)
    step = max(1, 2_000_000 // max(3 * p.t.size, 1))
    for lo in range(0, grid.size, step):
        g, j1 = grid[lo : lo + step], j1s[lo : lo + step]
        a = np.einsum("nij,gj->gni", p.rot_u, j1)
        b = _rz_grid(g, bf)
        w = _rz_grid(g, p.w_f) - p.w_u
        nrm = np.cross(a, b)
        nn = np.linalg.norm(nrm, axis=-1)
        wn = np.abs(np.einsum("gij,gij->gi", w, nrm / np.maximum(nn, 1e-9)[..., None]))
        out[lo : lo + step] = np.median(wn, axis=1) + 0.1 * np.mean(wn, axis=1)
    return out


def _initial_heading(p: _Prepared, j1: np.ndarray | None, j2: np.ndarray) -> float:
    """Grid search of a constant heading offset δ (10° steps, then 1°) minimising a robust
    cost of the residual with the starting axes (j1 None: from the start pose per δ)."""

    def best(grid: np.ndarray) -> float:
        if j1 is None:
            j1s = np.array([_start_pose_flexion_axis(p, j2, float(d)) for d in grid])
        else:
            j1s = np.broadcast_to(j1, (grid.size, 3))
        return float(grid[int(np.argmin(_heading_costs(p, j1s, j2, grid)))])

    coarse = best(np.radians(np.arange(-180.0, 180.0, 10.0)))
    return best(coarse + np.radians(np.arange(-10.0, 10.5, 1.0)))


@dataclass
class _Problem:
    """The least-squares problem of :func:`fit_elbow_axes`: parameters x = [j1 tangent angles
    (n1), j2 tangent angles (n2), carrying rates (nc), heading offsets at each recording's knots],
    the residuals r(x) (rad/s, all recordings' samples in order) and their Jacobian."""

    preps: list[_Prepared]
    j1_0: np.ndarray
    j2_0: np.ndarray
    t1: np.ndarray  # (n1 or 1, 3) tangent directions of j1
    t2: np.ndarray  # (2, 3) tangent directions of j2
    n1: int
    n2: int
    nc: int

    def unpack(self, x: np.ndarray):
        k = 0
        j1 = self.j1_0
        if self.n1:
            j1 = _unit(self.j1_0 + x[k : k + self.n1] @ self.t1)
            k += self.n1
        j2 = self.j2_0
        if self.n2:
            j2 = _unit(self.j2_0 + x[k : k + 2] @ self.t2)
            k += 2
        c = x[k : k + self.nc] if self.nc else np.zeros(2)
        k += self.nc
        deltas = []
        for p in self.preps:
            deltas.append(x[k : k + p.knots.size])
            k += p.knots.size
        return j1, j2, c, deltas

    def residuals(self, x: np.ndarray) -> np.ndarray:
        j1, j2, c, deltas = self.unpack(x)
        out = []
        for p, d in zip(self.preps, deltas, strict=True):
            wn, fd, pd, _ = _rates(p, j1, j2, d)
            out.append(wn + c[0] * fd + c[1] * pd)
        return np.concatenate(out)

    def jacobian(self, x: np.ndarray) -> sparse.csr_matrix | np.ndarray:
        """dr/dx, analytic (``_rates_jac``), as a sparse matrix: the axes and carrying rates
        touch every residual, a heading knot only its own recording's samples between its
        neighbouring knots (np.interp's weights). When that pattern is mostly filled (e.g. one
        recording with a constant heading offset: all of it) or the matrix is small (at most
        ``DENSE_JACOBIAN_SIZE`` entries), the same matrix as a dense array, which the solver
        multiplies faster."""
        n1, n2, nc = self.n1, self.n2, self.nc
        j1, j2, c, deltas = self.unpack(x)
        d1 = _unit_jac(self.j1_0 + x[:n1] @ self.t1, self.t1) if n1 else np.zeros((3, 0))
        d2 = _unit_jac(self.j2_0 + x[n1 : n1 + 2] @ self.t2, self.t2) if n2 else np.zeros((3, 0))
        ns = n1 + n2 + nc
        cols = ns + sum(p.knots.size for p in self.preps)
        blocks, col = [], ns
        for p, d in zip(self.preps, deltas, strict=True):
            dj1, dj2, dh, dc = _rates_jac(p, j1, j2, d, d1, d2, c)
            m = p.t.size
            shared = [dj1, dj2] + ([dc] if nc else [])
            if p.knots.size == 1:
                h_val, h_col = dh[:, None], np.full((m, 1), col)
            else:
                h_val = np.column_stack([dh * (1.0 - p.frac), dh * p.frac])
                h_col = col + np.column_stack([p.lo, p.lo + 1])
            val = np.hstack([*shared, h_val])
            idx = np.hstack([np.broadcast_to(np.arange(ns), (m, ns)), h_col])
            ptr = np.arange(m + 1) * val.shape[1]
            blocks.append(sparse.csr_matrix((val.ravel(), idx.ravel(), ptr), shape=(m, cols)))
            col += p.knots.size
        jac = sparse.vstack(blocks, format="csr")
        size = jac.shape[0] * jac.shape[1]
        return jac.toarray() if size <= DENSE_JACOBIAN_SIZE or jac.nnz > 0.5 * size else jac


def fit_elbow_axes(
    trials: list[JointTrial],
    j1_init: np.ndarray | None,
    j2_init: np.ndarray,
    *,
    j1_perpendicular_to: np.ndarray | None = None,
    fit_j1: bool = True,
    fit_j2: bool = True,
    carrying_model: bool = True,
    knot_s: float = np.inf,
    heading_init: list[float] | None = None,
) -> AxisFit:
    """Fit the flexion axis j1 (upper-arm sensor coordinates) and the pronation axis j2 (forearm
    sensor coordinates) to one or more recordings of both IMUs.

    Args:
        trials: recordings (``JointTrial``), each with its own heading offset(s).
        j1_init, j2_init: starting axes, e.g. x_U and y_F of the eqs. 2–5 calibration; they fix
            the signs of the result. ``j1_init=None``: the first recording starts with the upper
            arm vertical and the elbow flexed (the pronation protocol), and j1 starts from
            y_U × y_F there.
        j1_perpendicular_to: if given (upper-arm sensor coordinates, e.g. y_U), j1 is kept
            perpendicular to it and only its azimuth about it is fitted.
        fit_j1, fit_j2: False keeps that axis at its starting value.
        carrying_model: fit the carrying-angle rate γ̇ = c_f ḟ + c_p ṗ (see the module doc).
        knot_s: heading offset knot spacing (s); ``inf`` = one constant offset per trial.
        heading_init: starting heading offsets (rad), one per trial; default: a grid search.

    Returns: ``AxisFit``.
    """
    if not trials:
        raise InputError("fit_elbow_axes: no recordings given")
    j2_0 = _unit(j2_init)
    preps = [_prepare(tr, knot_s) for tr in trials]
    if j1_init is None:  # from the first recording's start pose (upper arm vertical)
        d_first = _initial_heading(preps[0], None, j2_0)
        j1_init = _start_pose_flexion_axis(preps[0], j2_0, d_first)
    j1_0 = _unit(j1_init)
    if j1_perpendicular_to is not None:
        yu = _unit(j1_perpendicular_to)
        j1_0 = _unit(j1_0 - (j1_0 @ yu) * yu)
        t1 = np.cross(yu, j1_0)[None, :]  # azimuth about y_U
    else:
        t1 = tangent_basis(j1_0)
    t2 = tangent_basis(j2_0)
    n1 = t1.shape[0] if fit_j1 else 0
    n2 = 2 if fit_j2 else 0
    nc = 2 if carrying_model else 0
    if heading_init is None:
        d0 = [_initial_heading(p, j1_0, j2_0) for p in preps]
    else:
        d0 = [float(h) for h in heading_init]
    nk = [p.knots.size for p in preps]
    x0 = np.concatenate(
        [np.zeros(n1 + n2 + nc), *[np.full(m, d) for m, d in zip(nk, d0, strict=True)]]
    )
    prob = _Problem(preps, j1_0, j2_0, t1, t2, n1, n2, nc)
    residuals = prob.residuals
    kw = dict(loss="soft_l1", x_scale=1.0, tr_solver="lsmr", jac=prob.jacobian)
    r0 = residuals(x0)
    scale = max(1.4826 * float(np.median(np.abs(r0))), np.radians(0.5))
    sol = least_squares(residuals, x0, f_scale=scale, **kw)
    r1 = sol.fun
    scale = max(1.4826 * float(np.median(np.abs(r1))), np.radians(0.5))
    sol = least_squares(residuals, sol.x, f_scale=scale, **kw)
    j1, j2, c, deltas = prob.unpack(sol.x)
    r = sol.fun
    m, npar = r.size, sol.x.size
    # IRLS form of the robust fit: weights ρ'(z), z = (r / scale)², soft-L1 ρ' = 1 / √(1 + z)
    wt = 1.0 / np.sqrt(1.0 + (r / scale) ** 2)
    jac = sparse.csr_matrix(sol.jac)  # sparse products: linear in the recordings' length
    jtj = (jac.T @ jac).toarray()
    # sandwich covariance H⁻¹ S H⁻¹ with S the Newey-West (Bartlett) long-run covariance of the
    # per-sample scores, computed within each recording: consecutive residuals are correlated
    # (the carrying angle drifts smoothly), which an i.i.d. σ²(JᵀJ)⁻¹ would ignore
    scores = sparse.csr_matrix(sparse.diags(np.sqrt(wt) * r) @ jac)
    lag = max(1, round(HAC_S * FIT_RATE_HZ))
    s_mat = np.zeros((npar, npar))
    start = 0
    for p in preps:
        g = scores[start : start + p.t.size]
        start += p.t.size
        s_mat += (g.T @ g).toarray()
        for k in range(1, min(lag, g.shape[0] - 1) + 1):
            c_k = (g[:-k].T @ g[k:]).toarray()
            s_mat += (1.0 - k / (lag + 1.0)) * (c_k + c_k.T)
    h_inv = np.linalg.pinv(jtj)
    cov_all = h_inv @ s_mat @ h_inv
    tau = float(np.trace(s_mat) / max(float(np.sum(scores.data**2)), 1e-300))
    na = n1 + n2
    cov = cov_all[:na, :na]
    std1 = float(np.degrees(np.sqrt(np.trace(cov[:n1, :n1])))) if n1 else 0.0
    std2 = float(np.degrees(np.sqrt(np.trace(cov[n1:na, n1:na])))) if n2 else 0.0
    block = jtj[:na, :na]
    if na:
        dscale = np.sqrt(np.maximum(np.diag(block), 1e-300))
        ev = np.linalg.eigvalsh(block / np.outer(dscale, dscale))
        cond = float(ev[-1] / max(ev[0], 1e-300))
    else:
        cond = 1.0
    fds, pds = [], []
    for p, d in zip(preps, deltas, strict=True):
        _, fd, pd, _ = _rates(p, j1, j2, d)
        fds.append(fd * np.sqrt(p.dt))
        pds.append(pd * np.sqrt(p.dt))
    dur = sum(float(p.t.size * p.dt) for p in preps)
    fd_all, pd_all = np.concatenate(fds), np.concatenate(pds)
    dts = np.concatenate([np.full(p.t.size, p.dt) for p in preps])
    return AxisFit(
        j1=j1,
        j2=j2,
        j1_std_deg=std1,
        j2_std_deg=std2,
        carrying_rate=(float(c[0]), float(c[1])),
        heading_deg=[np.degrees(d) for d in deltas],
        residual_dps=float(np.degrees(scale)),
        samples=m,
        flexion_rms_dps=float(np.degrees(np.sqrt(np.sum(fd_all**2) / dur))),
        pronation_rms_dps=float(np.degrees(np.sqrt(np.sum(pd_all**2) / dur))),
        flexion_path_deg=float(np.degrees(np.sum(np.abs(fd_all) * np.sqrt(dts)))),
        pronation_path_deg=float(np.degrees(np.sum(np.abs(pd_all) * np.sqrt(dts)))),
        condition=cond,
        correlation_samples=tau,
        cov=cov,
    )
