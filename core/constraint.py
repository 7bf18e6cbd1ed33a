"""The elbow constraint (Luinge, Veltink & Baten 2007, section 2.2) and better methods.

Both segments run the orientation filter of ``core.orientation`` on signals expressed in segment
coordinates (so the filter estimates segment -> global directly). The adduction angle is
γ ≈ x_U · y_F (eq. 6); with the orientation errors θ of eq. 7 (true axis = estimate rotated by θ)

    γ_true - γ_est = (x_U × y_F) · θ_U + (y_F × x_U) · θ_F            (eq. 8, rearranged)

which is eq. 9's H with the second block (y_F × x_U)ᵀ, ordered like θ (the corrections of the
printed paper are listed in docs/methods/filter-and-constraint.md).

Methods (``method=``):

``"paper"``
    Eqs. 9-12 every sample: γ = 0 with variance R = adduction_std²; K = Q Hᵀ (H Q Hᵀ + R)⁻¹ with
    Q = diag(Q_θ^U, Q_θ^F) from the two separate filters (no cross-covariance). The paper does
    not say whether the covariances shrink: we reduce them by the update (Kalman form) and then
    drop the cross-covariance the update creates, so the two filters stay separate and the
    constraint's weight follows the growing heading uncertainty instead of turning into a hard
    constraint as an unreduced Q_θ grows. Each segment's whole error state (orientation and gyro
    offset, through its own θ-offset covariance) is corrected: the literal orientation-only
    correction with reduced θθ blocks leaves the covariance indefinite and diverged on the
    simulator.

``"joint"``
    One Kalman filter over both segments (16 error states + 2 carrying-angle parameters) with
    full cross-covariances. The constraint is the pseudo-measurement
    sin γ_true = c0 + c1 · flexion, var R, so the carrying angle (not zero, changing with
    flexion) is estimated instead of forced to zero; c0 and c1 are random walks. The update
    corrects orientations, gyro offsets and carrying parameters of both segments consistently.

Both accept ``offline=True``: a Rauch-Tung-Striebel smoother over the whole trial on the same
error state, which takes back the relative heading error that built up while the adduction axis
was horizontal (unobservable) once it is observed again.

Start-up: each filter's heading is arbitrary, so the relative heading of the two estimates is at
first unknown (possibly 180° off), far beyond a linearised update. ``align_relative_heading`` finds
it by a grid search: the forearm estimate is turned about the vertical by the ψ that minimises
Σ (x_U · Rz(ψ) y_F)² over the samples seen so far; it is accepted once the best ψ beats every ψ
more than ``align_width_deg`` (15°) away by a clear margin (``align_margin_deg``, 5° RMS).
Online, the constraint starts at that sample (the samples before it are unconstrained);
offline, the whole trial is used and the constraint runs from the first sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from core import _kernels as kern
from core.errors import InputError
from core.heading_bank import HeadingBank, turn_forearm
from core.kinematics import check_side
from core.orientation import (
    DEFAULT_PARAMS,
    FilterParams,
    check_params,
    initial_cov,
    initial_quat,
)

__all__ = [
    "METHODS",
    "ArmFilter",
    "ArmParams",
    "ArmState",
    "align_relative_heading",
    "heading_products",
    "method_code",
    "scan_alignment",
]

METHODS = ("paper", "joint")
JOINT_NC = 4  # carrying-angle states of "joint": c0, c1 (flexion), c2 (pronation), r


def method_code(method: str | None, adduction_std_deg: float | None) -> int:
    """Kernel code of a method name; ``None`` (or adduction_std_deg None) = no constraint."""
    if adduction_std_deg is None or method is None:
        return kern.METHOD_NONE
    if method == "paper":
        return kern.METHOD_PAPER
    if method == "joint":
        return kern.METHOD_JOINT
    raise InputError(f"method: expected one of {METHODS} or None, got {method!r}")


@dataclass(frozen=True)
class ArmParams:
    """Parameters of the two-segment filter beyond the single-segment ``FilterParams``."""

    filter: FilterParams = field(default_factory=lambda: DEFAULT_PARAMS)
    heading_init_std_deg: float = 5.0  # "paper": std of the relative heading after the alignment
    # "joint": prior mean of the carrying angle (valgus +, deg) in extension and at 135° flexion,
    # linear in between: an adult elbow's valgus turning to varus (Morrey & Chao 1976)
    carry_init_deg: float = 10.0
    carry_flexed_deg: float = -5.0
    carry_init_std_deg: float = 15.0  # "joint": prior std of c0 (as an angle)
    carry_slope_init_std: float = 0.15  # "joint": prior std of c1 (sin γ per rad of flexion)
    carry_pron_init_std: float = 0.1  # "joint": prior std of c2 (sin γ per rad of pronation)
    carry_rw: float = 2e-3  # "joint": random walk of c0, c1, c2 (1/√s)
    carry_ou_std_deg: float = 8.0  # "joint": std of the motion-driven carrying part r
    carry_ou_variants_deg: tuple[float, ...] = ()  # "joint": r's stds run as variants; () = one
    carry_ou_rad: float = 2.0  # "joint": relative rotation (rad) over which r decorrelates
    common_heading_cap_deg: float = 20.0  # "joint": cap on the common heading's std
    bank_size: int = 12  # "joint": relative-heading hypotheses at the start (360° / bank_size)
    bank_heading_std_deg: float = 12.0  # "joint": std of each hypothesis' relative heading
    bank_block_s: float = 0.5  # "joint": hypotheses are compared every this many seconds
    bank_corr_s: float = 0.1  # "joint": innovations count as one independent look per this
    bank_prune: float = 12.0  # "joint": drop hypotheses this far (log-likelihood) below the best
    bank_merge_deg: float = 5.0  # "joint": hypotheses closer than this (relative orientation) merge
    rom_flexion_deg: tuple[float, float] = (-15.0, 165.0)  # "joint": elbow flexion range (deg)
    rom_std_deg: float = 5.0  # "joint": softness of the range-of-motion evidence (deg)
    bank_commit: float = 3.0  # "joint": lead over every distinct rival that commits the estimate
    bank_distinct_deg: float = 20.0  # "joint": hypotheses farther apart than this are rivals ...
    bank_distinct_sigma: float = 4.0  # ... and than this many stds of the leader's relative heading
    watch_s: float = 5.0  # "joint": window of the innovation watch after settling (0: off)
    watch_margin: float = 10.0  # "joint": re-seed the bank when the window's excess passes this
    gate: float = 0.0  # constraint skipped while |H| <= gate
    align_margin_deg: float = 5.0  # accept ψ when every ψ farther than align_width_deg ...
    align_width_deg: float = 15.0  # ... explains γ worse by this much (RMS of sin γ, as deg)
    align_min_s: float = 2.0  # never align on less data than this
    align_step_deg: float = 2.0  # grid step of the alignment search
    align_check_s: float = 0.1  # the alignment is tested every this many seconds

    def kernel_params(self, adduction_std_deg: float | None) -> np.ndarray:
        add_var = 0.0 if adduction_std_deg is None else math.radians(adduction_std_deg) ** 2
        prm = self.filter.as_array(adduction_var=add_var, carry_rw=self.carry_rw, gate=self.gate)
        prm[kern.P_CARRY_OU_STD] = math.sin(math.radians(self.carry_ou_std_deg))
        prm[kern.P_CARRY_OU_RAD] = self.carry_ou_rad
        prm[kern.P_COMMON_HEAD_CAP] = math.radians(self.common_heading_cap_deg)
        return prm


def _heading_terms(q_upper: np.ndarray, q_fore: np.ndarray):
    """Per-sample A, B, C with x_U · Rz(ψ) y_F = A + B cos ψ + C sin ψ."""
    from scipy.spatial.transform import Rotation

    xu = Rotation.from_quat(q_upper, scalar_first=True).apply([1.0, 0.0, 0.0])
    yf = Rotation.from_quat(q_fore, scalar_first=True).apply([0.0, 1.0, 0.0])
    a = xu[:, 2] * yf[:, 2]
    b = xu[:, 0] * yf[:, 0] + xu[:, 1] * yf[:, 1]
    c = xu[:, 1] * yf[:, 0] - xu[:, 0] * yf[:, 1]
    return a, b, c


def heading_products(q_upper: np.ndarray, q_fore: np.ndarray) -> np.ndarray:
    """(N, 6) per-sample products [AA, BB, CC, AB, AC, BC] of the alignment cost."""
    a, b, c = _heading_terms(q_upper, q_fore)
    return np.stack([a * a, b * b, c * c, a * b, a * c, b * c], axis=1)


def scan_alignment(
    cums: np.ndarray, counts: np.ndarray, params: ArmParams | None = None
) -> tuple[float | None, int]:
    """First row of cumulative sums ``cums`` (K, 6) over ``counts`` (K,) samples at which the
    best ψ is unambiguous: returns (ψ rad, row) or (None, -1)."""
    p = params or ArmParams()
    if cums.shape[0] == 0:
        return None, -1
    psi = np.radians(np.arange(-180.0, 180.0, p.align_step_deg))
    cp, sp = np.cos(psi), np.sin(psi)
    basis = np.stack([np.ones_like(psi), cp**2, sp**2, 2 * cp, 2 * sp, 2 * cp * sp])
    cost = (cums / np.maximum(counts, 1.0)[:, None]) @ basis  # (K, grid)
    best = np.argmin(cost, axis=1)
    dpsi = np.abs(np.angle(np.exp(1j * (psi[None, :] - psi[:, None]))))  # (grid, grid)
    far = dpsi > np.radians(p.align_width_deg)
    rival = np.where(far[best], cost, np.inf).min(axis=1)
    margin = math.sin(math.radians(p.align_margin_deg)) ** 2
    ok = np.nonzero(rival - cost[np.arange(cost.shape[0]), best] > margin)[0]
    if ok.size == 0:
        return None, -1
    i = int(ok[0])
    return float(psi[best[i]]), i


def check_indices(start: int, stop: int, rate_hz: float, params: ArmParams) -> np.ndarray:
    """Global sample indices in [start, stop) at which the alignment is tested: every
    ``align_check_s`` from ``align_min_s`` on (fixed, so chunking does not change the result)."""
    step = max(1, round(params.align_check_s * rate_hz))
    first = max(0, round(params.align_min_s * rate_hz) - 1)
    lo = max(start, first)
    lo = first + -(-(lo - first) // step) * step
    return np.arange(lo, stop, step)


def align_relative_heading(
    q_upper: np.ndarray, q_fore: np.ndarray, rate_hz: float, params: ArmParams | None = None
) -> tuple[float | None, int]:
    """Relative heading ψ (rad) to turn the forearm estimate by, and the sample it is known at.

    Evaluates the least-squares cost of γ = 0 on a grid of ψ over growing prefixes (tested every
    ``align_check_s`` from ``align_min_s`` on) of the unconstrained estimates and returns the
    first prefix whose best ψ is unambiguous. Returns (None, -1) if none is.
    """
    p = params or ArmParams()
    cums = np.cumsum(heading_products(q_upper, q_fore), axis=0)
    ks = check_indices(0, cums.shape[0], rate_hz, p)
    psi, i = scan_alignment(cums[ks], ks + 1.0, p)
    return (psi, int(ks[i])) if psi is not None else (None, -1)


def rotate_heading(q: np.ndarray, psi: float) -> np.ndarray:
    """Rz(ψ) ⊗ q for [w, x, y, z] quaternion(s)."""
    h = np.array([math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)])
    qq = np.atleast_2d(q)
    w, x, y, z = qq.T
    hw, hz = h[0], h[3]
    out = np.stack([hw * w - hz * z, hw * x - hz * y, hw * y + hz * x, hw * z + hz * w], axis=1)
    return out.reshape(np.shape(q))


@dataclass
class ArmState:
    """Mutable state of the two-segment filter (nominal values and error covariance)."""

    q: np.ndarray  # (2, 4) upper arm, forearm: segment -> global
    bias: np.ndarray  # (2, 3) gyro offsets in segment coordinates
    move: np.ndarray  # (2, N_MOVE) movement states (global xy) and rest detector
    carry: np.ndarray  # (nc,) carrying-angle parameters
    P: np.ndarray  # (n, n)

    def copy(self) -> ArmState:
        return ArmState(
            self.q.copy(), self.bias.copy(), self.move.copy(), self.carry.copy(), self.P.copy()
        )


def carry_prior_mean(params: ArmParams, nc: int, side: str = "right") -> np.ndarray:
    """(nc,) prior mean of the carrying-angle states (sin γ = c0 + c1 φ + c2 ρ + r, γ =
    asin(x_U · y_F), φ flexion in rad): c0 from ``carry_init_deg`` (extension), c1 from the
    change to ``carry_flexed_deg`` at 135° flexion; the pronation slope and the motion part start
    at 0. On a right arm γ = -carrying angle; the filter runs on the arm's own segment frames, and
    a left arm's x axes are mirrored and negated, so there γ = +carrying angle and the mean
    changes sign."""
    mean = np.zeros(nc)
    sign = -1.0 if side == "right" else 1.0
    ext = sign * math.sin(math.radians(params.carry_init_deg))
    if nc >= 1:
        mean[0] = ext
    if nc >= 2:
        flexed = sign * math.sin(math.radians(params.carry_flexed_deg))
        mean[1] = (flexed - ext) / math.radians(135.0)
    return mean


def initial_state(acc_u0, acc_f0, params: ArmParams, nc: int, side: str = "right") -> ArmState:
    f = params.filter
    n = 16 + nc
    P = np.zeros((n, n))
    P[:8, :8] = initial_cov(f)
    P[8:16, 8:16] = initial_cov(f)
    if nc >= 1:
        P[16, 16] = math.sin(math.radians(params.carry_init_std_deg)) ** 2
    if nc >= 2:
        P[17, 17] = params.carry_slope_init_std**2
    if nc >= 3:
        P[18, 18] = params.carry_pron_init_std**2
    if nc >= 4:
        P[19, 19] = math.sin(math.radians(params.carry_ou_std_deg)) ** 2
    return ArmState(
        np.stack([initial_quat(acc_u0), initial_quat(acc_f0)]),
        np.zeros((2, 3)),
        np.zeros((2, kern.N_MOVE)),
        carry_prior_mean(params, nc, side),
        P,
    )


@dataclass
class ArmChunk:
    """Outputs of a run over a chunk of samples."""

    q: np.ndarray  # (2, N, 4)
    bias: np.ndarray  # (2, N, 3)
    cov: np.ndarray  # (2, N, 3, 3)
    carry: np.ndarray  # (N, nc)
    adduction: np.ndarray  # (N,) x_U · y_F
    innov: np.ndarray | None = None  # (N,) constraint innovation (nan: not applied)
    innov_var: np.ndarray | None = None  # (N,) its variance
    decay: np.ndarray | None = None  # (N,) decay of the motion-driven carrying part
    flexion: np.ndarray | None = None  # (N,) elbow flexion of the estimate (rad)
    st_P: np.ndarray | None = None
    st_dx: np.ndarray | None = None


def run_chunk(
    state: ArmState,
    acc: np.ndarray,
    gyr: np.ndarray,
    rate_hz: float,
    prm: np.ndarray,
    method: int,
    predict_first: bool,
    store: bool = False,
) -> ArmChunk:
    """Run the compiled recursion over (2, N, 3) segment-frame signals, updating ``state``."""
    nsamp = acc.shape[1]
    n = state.P.shape[0]
    nc = state.carry.shape[0]
    out = ArmChunk(
        np.empty((2, nsamp, 4)),
        np.empty((2, nsamp, 3)),
        np.empty((2, nsamp, 3, 3)),
        np.empty((nsamp, nc)),
        np.empty(nsamp),
        np.empty(nsamp),
        np.empty(nsamp),
        np.empty(nsamp),
        np.empty(nsamp),
        np.empty((nsamp if store else 0, n, n)),
        np.empty((nsamp if store else 0, n)),
    )
    kern.run_filter(
        acc, gyr, 1.0 / rate_hz, prm, method, nc, state.q, state.bias, state.move, state.carry,
        state.P, predict_first, out.q, out.bias, out.cov, out.carry, out.adduction, store,
        out.st_P, out.st_dx, out.innov, out.innov_var, out.decay, out.flexion,
    )  # fmt: skip
    return out


class ArmFilter:
    """Online two-segment filter: feed segment-frame samples of both IMUs as they arrive.

    ``update_batch(acc, gyr)`` takes (2, M, 3) arrays (upper arm first, in segment coordinates)
    and returns an ``ArmChunk``. Before the relative heading is known the filter runs without the
    constraint and accumulates the alignment terms; at the first sample where the alignment is
    unambiguous it turns the forearm estimate by ψ and enables the constraint. Stepping sample by
    sample gives the same result as one call on all samples.
    """

    def __init__(
        self,
        rate_hz: float,
        *,
        method: str | None = "paper",
        adduction_std_deg: float | None = 10.0,
        params: ArmParams | None = None,
        side: str = "right",
    ) -> None:
        check_side(side)
        self.rate_hz = float(rate_hz)
        self.side = side
        self.params = check_params(params, ArmParams) or ArmParams()
        self.method = method_code(method, adduction_std_deg)
        self.nc = JOINT_NC if self.method == kern.METHOD_JOINT else 0
        self.prm = self.params.kernel_params(adduction_std_deg)
        self.state: ArmState | None = None
        self.bank: HeadingBank | None = None
        self.aligned = self.method == kern.METHOD_NONE
        self.align_at: int | None = None
        self.relative_heading: float | None = None
        self._seen = 0
        self._sums = np.zeros(6)

    def _constrain(self, psi: float) -> None:
        # the forearm's θ rotates with it; its heading becomes uncertain by the alignment error
        turn_forearm(self.state, psi, math.radians(self.params.heading_init_std_deg) ** 2)
        self.relative_heading = psi
        self.aligned = True

    def update_batch(self, acc: np.ndarray, gyr: np.ndarray) -> ArmChunk:
        acc = np.ascontiguousarray(acc, dtype=np.float64)
        gyr = np.ascontiguousarray(gyr, dtype=np.float64)
        m = acc.shape[1]
        predict_first = self.state is not None
        if not predict_first:
            self.state = initial_state(acc[0, 0], acc[1, 0], self.params, self.nc, self.side)
        if self.method == kern.METHOD_JOINT:
            if self.bank is None:
                self.bank = HeadingBank(self.rate_hz, self.params, self.prm, self.nc, self.side)
                self.bank.seed(self.state, 0)
            out = self.bank.run(acc, gyr, predict_first)
            self.state = self.bank.best.state
            self._seen += m
            self.align_at = 0  # constrained from the first sample (the bank's likeliest)
            self.relative_heading = float(self.bank.best.offset)
            return out
        parts = []
        pos = 0
        # Until aligned, work in blocks so that the unconstrained probe does not run far ahead.
        block = max(1, round(self._ALIGN_BLOCK_S * self.rate_hz))
        while pos < m and not self.aligned:
            end = min(m, pos + block)
            parts.append(self._unaligned(acc[:, pos:end], gyr[:, pos:end], predict_first))
            predict_first = True
            pos = end
        if pos < m:
            parts.append(
                run_chunk(
                    self.state,
                    acc[:, pos:],
                    gyr[:, pos:],
                    self.rate_hz,
                    self.prm,
                    self.method,
                    predict_first,
                )
            )
            self._seen += m - pos
        return _concat(*parts)

    @property
    def settled_at(self) -> int | None:
        """Sample from which the relative heading is settled: "joint", where one hypothesis of
        the bank was left (None while several remain); other methods, the alignment sample."""
        if self.bank is not None:
            return self.bank.settled_at
        return self.align_at

    _ALIGN_BLOCK_S = 5.0

    def _unaligned(self, acc, gyr, predict_first: bool) -> ArmChunk:
        """Run unconstrained, look for the alignment sample, constrain the rest of the chunk."""
        m = acc.shape[1]
        probe = self.state.copy()
        free = run_chunk(probe, acc, gyr, self.rate_hz, self.prm, kern.METHOD_NONE, predict_first)
        cums = self._sums + np.cumsum(heading_products(free.q[0], free.q[1]), axis=0)
        ks = check_indices(self._seen, self._seen + m, self.rate_hz, self.params) - self._seen
        psi, i = scan_alignment(cums[ks], self._seen + ks + 1.0, self.params)
        if psi is None:
            self.state = probe
            self._sums = cums[-1]
            self._seen += m
            return _pad_carry(free, self.nc)
        kk = int(ks[i])  # alignment sample within this chunk
        head = run_chunk(
            self.state, acc[:, : kk + 1], gyr[:, : kk + 1], self.rate_hz, self.prm,
            kern.METHOD_NONE, predict_first,
        )  # fmt: skip
        self._constrain(psi)
        self.align_at = self._seen + kk
        self._seen += kk + 1
        if kk + 1 == m:
            return _pad_carry(head, self.nc)
        tail = run_chunk(
            self.state, acc[:, kk + 1 :], gyr[:, kk + 1 :], self.rate_hz, self.prm,
            self.method, True,
        )  # fmt: skip
        self._seen += m - kk - 1
        return _concat(_pad_carry(head, self.nc), tail)


def _pad_carry(ch: ArmChunk, nc: int) -> ArmChunk:
    if ch.carry.shape[1] == nc:
        return ch
    carry = np.full((ch.carry.shape[0], nc), np.nan)
    return ArmChunk(ch.q, ch.bias, ch.cov, carry, ch.adduction, ch.innov, ch.innov_var, ch.decay,
                    ch.flexion)  # fmt: skip


def _slice(ch: ArmChunk, a: int, b: int) -> ArmChunk:
    """Samples a..b-1 of a chunk."""
    return ArmChunk(ch.q[:, a:b], ch.bias[:, a:b], ch.cov[:, a:b], ch.carry[a:b],
                    ch.adduction[a:b], ch.innov[a:b], ch.innov_var[a:b], ch.decay[a:b],
                    ch.flexion[a:b])  # fmt: skip


def _concat(*parts: ArmChunk) -> ArmChunk:
    """One chunk from consecutive chunks (concatenated once: no quadratic copying)."""
    if len(parts) == 1:
        return parts[0]
    return ArmChunk(
        np.concatenate([p.q for p in parts], axis=1),
        np.concatenate([p.bias for p in parts], axis=1),
        np.concatenate([p.cov for p in parts], axis=1),
        np.concatenate([p.carry for p in parts], axis=0),
        np.concatenate([p.adduction for p in parts]),
        np.concatenate([p.innov for p in parts]),
        np.concatenate([p.innov_var for p in parts]),
        np.concatenate([p.decay for p in parts]),
        np.concatenate([p.flexion for p in parts]),
    )
