"""Orientation of the upper arm and forearm from two IMUs with the elbow constraint.

``estimate_arm`` is the public entry point (``core.estimate_arm``); ``core.constraint`` has the
methods and the online ``ArmFilter``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core import _kernels as kern
from core.constraint import (
    JOINT_NC,
    ArmFilter,
    ArmParams,
    _concat,
    align_relative_heading,
    initial_state,
    method_code,
    rotate_heading,
    run_chunk,
)
from core.errors import InputError
from core.kinematics import check_side, elbow_angles_deg
from core.orientation import FilterParams, check_imu, check_params

__all__ = ["ArmResult", "estimate_arm", "to_segment_frame"]


@dataclass(frozen=True)
class ArmResult:
    """Output of ``estimate_arm`` (N samples).

    upper_quat, fore_quat: (N, 4) segment -> global [w, x, y, z]; the common heading is
    arbitrary, the relative heading is what the constraint estimates.
    adduction_deg: (N,) estimated adduction γ = asin(x_U · y_F) in degrees, mirrored for a left
    arm like ``core.kinematics.adduction_deg(..., side=side)`` (varus +).
    elbow_deg: (N, 3) ISB flexion, carrying angle (valgus +), pronation in degrees for the
    ``side`` given to ``estimate_arm`` (``core.kinematics.elbow_angles_deg(..., side=side)``).
    upper_cov, fore_cov: (N, 3, 3) orientation error covariances (global, rad²).
    upper_gyro_bias, fore_gyro_bias: (N, 3) gyro offsets in segment coordinates (rad/s).
    carrying: (N, 2) "joint" only: estimated carrying parameters (c0, c1) of
    sin γ = c0 + c1·flexion (NaN before the alignment and for other methods).
    relative_heading_deg: the start-up alignment of the forearm heading (None if never found;
    "joint": the offset of the winning heading hypothesis).
    align_index: sample at which the constraint started (-1: never). "joint" constrains from
    sample 0 with a bank of relative-heading hypotheses (``core.heading_bank``), its output the
    likeliest: 0, or -1 if the likeliest never led every distinct rival (the relative heading
    was never observable in the trial, e.g. an arm held still).
    committed_index: "joint": the sample where the likeliest hypothesis first led every distinct
    rival (farther than ``ArmParams.bank_distinct_deg`` and ``bank_distinct_sigma`` stds of its
    relative heading) by ``ArmParams.bank_commit`` (-1: never); before it the relative
    heading is the best guess among rivals the data cannot yet tell apart.
    settled_index: "joint": the sample after which one heading hypothesis was left (-1: several
    remained to the end; other methods: -1).
    realignments: "joint": samples at which the innovation watch found the relative heading
    inconsistent and seeded a new bank of hypotheses (online; offline the winner's history).
    """

    upper_quat: np.ndarray
    fore_quat: np.ndarray
    adduction_deg: np.ndarray
    elbow_deg: np.ndarray
    upper_cov: np.ndarray
    fore_cov: np.ndarray
    upper_gyro_bias: np.ndarray
    fore_gyro_bias: np.ndarray
    carrying: np.ndarray
    relative_heading_deg: float | None
    align_index: int
    committed_index: int = -1
    settled_index: int = -1
    realignments: tuple[int, ...] = ()


def _check_rotation(m, name: str) -> np.ndarray:
    try:
        r = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a (3, 3) rotation matrix R_SF, got {m!r}") from None
    if (
        r.shape != (3, 3)
        or not np.all(np.isfinite(r))
        or not np.allclose(r @ r.T, np.eye(3), atol=1e-6)
        or np.linalg.det(r) < 0
    ):
        raise InputError(
            f"{name}: expected a (3, 3) rotation matrix R_SF (orthonormal, det +1, columns = "
            "segment axes in sensor coordinates); run the sensor-to-segment calibration"
        )
    return r


def to_segment_frame(vec: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Express (N, 3) sensor-frame vectors in segment coordinates: v_F = R_SFᵀ v_S."""
    return np.ascontiguousarray(vec @ rotation)


def estimate_arm(
    upper_acc: np.ndarray,
    upper_gyr: np.ndarray,
    fore_acc: np.ndarray,
    fore_gyr: np.ndarray,
    rate_hz: float,
    *,
    upper_rotation: np.ndarray,
    fore_rotation: np.ndarray,
    adduction_std_deg: float | None = 10.0,
    method: str | None = "paper",
    offline: bool = False,
    params: ArmParams | None = None,
    side: str = "right",
) -> ArmResult:
    """Upper-arm and forearm orientation with the elbow constraint.

    Args:
        upper_acc, upper_gyr, fore_acc, fore_gyr: (N, 3) sensor-frame signals (m/s², rad/s).
        rate_hz: sampling rate (Hz), the same for both IMUs (synchronise them first).
        upper_rotation, fore_rotation: (3, 3) R_SF of each IMU (columns: segment x, y, z in
            sensor coordinates); x of the upper arm is the flexion axis, y of the forearm the
            pronation axis.
        adduction_std_deg: √R, the std of the adduction about its model (deg); None = no
            constraint (the two segments are filtered independently).
        method: "paper" (eqs. 6-12, γ = 0) or "joint" (one filter over both segments that also
            estimates the carrying angle); see ``core.constraint``.
        offline: smooth over the whole trial (RTS) instead of filtering causally.
        params: filter parameters (default ``ArmParams()``).
        side: "right" or "left" arm: the convention of ``elbow_deg`` and ``adduction_deg``
            (a left arm is mirrored onto a right one, so the signs mean the same on both sides).

    Returns:
        ``ArmResult`` (.upper_quat, .fore_quat (N, 4) segment -> global, .adduction_deg (N,),
        .elbow_deg (N, 3) and more).
    """
    check_side(side)
    ua, ug, rate = check_imu(upper_acc, upper_gyr, rate_hz, "upper arm")
    fa, fg, _ = check_imu(fore_acc, fore_gyr, rate_hz, "forearm")
    if ua.shape[0] != fa.shape[0]:
        raise InputError(
            f"upper arm has {ua.shape[0]} samples but forearm has {fa.shape[0]}; "
            "synchronise the two IMUs to common samples first"
        )
    if adduction_std_deg is not None:
        try:
            std = float(adduction_std_deg)
        except (TypeError, ValueError):
            raise InputError(
                f"adduction_std_deg: expected degrees or None, got {adduction_std_deg!r}"
            ) from None
        if not (math.isfinite(std) and std > 0):
            raise InputError(f"adduction_std_deg: must be > 0 (or None), got {adduction_std_deg!r}")
        adduction_std_deg = std
    code = method_code(method, adduction_std_deg)
    ru = _check_rotation(upper_rotation, "upper_rotation")
    rf = _check_rotation(fore_rotation, "fore_rotation")
    p = check_params(params, ArmParams) or ArmParams()
    check_params(p.filter, FilterParams, "params.filter")
    acc = np.stack([to_segment_frame(ua, ru), to_segment_frame(fa, rf)])
    gyr = np.stack([to_segment_frame(ug, ru), to_segment_frame(fg, rf)])
    settled, realign, committed = -1, (), -1
    if offline:
        out, psi, k, bank = _offline(acc, gyr, rate, code, adduction_std_deg, p, side)
    else:
        filt = ArmFilter(rate, method=method, adduction_std_deg=adduction_std_deg, params=p,
                         side=side)  # fmt: skip
        out = filt.update_batch(acc, gyr)
        psi, k = filt.relative_heading, (filt.align_at if filt.align_at is not None else -1)
        bank = filt.bank
        if code == kern.METHOD_NONE:
            k = -1
    if bank is not None:
        committed = bank.committed_at if bank.committed_at is not None else -1
        k = 0 if committed >= 0 else -1
        settled = bank.settled_at if bank.settled_at is not None else -1
        realign = tuple(bank.realignments)
    nc = JOINT_NC
    carrying = out.carry if out.carry.shape[1] == nc else np.full((acc.shape[1], nc), np.nan)
    qu, qf = out.q[0], out.q[1]
    gamma = np.degrees(np.arcsin(np.clip(out.adduction, -1.0, 1.0)))
    return ArmResult(
        upper_quat=qu,
        fore_quat=qf,
        adduction_deg=gamma if side == "right" else -gamma,  # the mirror flips x_U
        elbow_deg=elbow_angles_deg(qu, qf, side=side),
        upper_cov=out.cov[0],
        fore_cov=out.cov[1],
        upper_gyro_bias=out.bias[0],
        fore_gyro_bias=out.bias[1],
        carrying=carrying,
        relative_heading_deg=None if psi is None else math.degrees(psi),
        align_index=k,
        committed_index=committed if bank is not None else -1,
        settled_index=settled,
        realignments=realign,
    )


def _offline(acc, gyr, rate, code, adduction_std_deg, p: ArmParams, side: str):
    """Offline: filter forward, then RTS-smooth.

    "joint": the bank of heading hypotheses runs forward over the whole trial; the winner's
    history (its seed and those of its ancestors, when the bank was re-seeded) is run again piece
    by piece with the covariances stored, and each piece is smoothed. "paper": the grid alignment
    on the whole trial, then the constrained filter from sample 0.
    """
    if code == kern.METHOD_JOINT:
        return _offline_joint(acc, gyr, rate, adduction_std_deg, p, side)
    prm = p.kernel_params(adduction_std_deg)
    psi, k = None, -1
    if code != kern.METHOD_NONE:
        free = run_chunk(initial_state(acc[0, 0], acc[1, 0], p, 0), acc, gyr, rate, prm,
                         kern.METHOD_NONE, False)  # fmt: skip
        psi, k = align_relative_heading(free.q[0], free.q[1], rate, p)
    state = initial_state(acc[0, 0], acc[1, 0], p, 0)
    method = code
    if code != kern.METHOD_NONE:
        if psi is None:
            method = kern.METHOD_NONE  # never observable: no constraint can be trusted
        else:
            state.q[1] = rotate_heading(state.q[1], psi)
            state.P[10, 10] += math.radians(p.heading_init_std_deg) ** 2
            k = 0
    fwd = _smoothed(state, acc, gyr, rate, prm, method, False)
    return fwd, psi, k, None


def _offline_joint(acc, gyr, rate, adduction_std_deg, p: ArmParams, side: str):
    filt = ArmFilter(rate, method="joint", adduction_std_deg=adduction_std_deg, params=p,
                     side=side)  # fmt: skip
    filt.update_batch(acc, gyr)
    best = filt.bank.best
    prm = best.prm
    pieces = []
    n = acc.shape[1]
    for i, (start, seed) in enumerate(best.lineage):
        stop = best.lineage[i + 1][0] if i + 1 < len(best.lineage) else n
        if stop > start:
            pieces.append(_smoothed(seed.copy(), acc[:, start:stop], gyr[:, start:stop], rate,
                                    prm, kern.METHOD_JOINT, start > 0))  # fmt: skip
    out = _concat(*pieces)
    return out, filt.relative_heading, 0, filt.bank


def _smoothed(state, acc, gyr, rate, prm, method, predict_first):
    """Forward run with stored covariances, then the RTS smoother (outputs replaced in place)."""
    fwd = run_chunk(state, acc, gyr, rate, prm, method, predict_first, store=True)
    sm_q = np.empty_like(fwd.q)
    sm_b = np.empty_like(fwd.bias)
    sm_cov = np.empty_like(fwd.cov)
    sm_c = np.empty_like(fwd.carry)
    kern.rts_smooth(fwd.q, fwd.bias, fwd.carry, fwd.st_P, fwd.st_dx, fwd.decay, 1.0 / rate, prm,
                    sm_q, sm_b, sm_cov, sm_c)  # fmt: skip
    xu = _axis(sm_q[0], 0)
    yf = _axis(sm_q[1], 1)
    fwd.q, fwd.bias, fwd.cov, fwd.carry = sm_q, sm_b, sm_cov, sm_c
    fwd.adduction = np.sum(xu * yf, axis=1)
    fwd.st_P = fwd.st_dx = None
    return fwd


def _axis(q: np.ndarray, i: int) -> np.ndarray:
    """Column i of the rotation matrices of (N, 4) [w,x,y,z] quaternions."""
    w, x, y, z = q.T
    if i == 0:
        return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], 1)
    return np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], 1)
