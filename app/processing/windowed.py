"""Long gap-free stretches estimated in overlapping windows: memory bounded by the window.

``core.estimate_arm(offline=True)`` smooths a stretch in one piece and keeps every error
covariance of it while it does (the joint filter: about 4 KB per sample, 1.4 GB per hour at
100 Hz; the free filter about 2.5 KB), so an 8-h shift in one piece needs ~14 GB. Here a stretch
longer than ``WINDOW_S + 2 * OVERLAP_S`` is cut into pieces of about ``WINDOW_S`` (the kept
part); each piece is estimated on its own together with ``OVERLAP_S`` before and after it (a
fresh estimator per window, started on data the previous window also saw), and the pieces are
joined where both windows have settled:

- the joint estimator's bank of relative-heading hypotheses needs ~15–35 s of arm movement to
  commit (``ArmResult.committed_index``); a window's first ``OVERLAP_S`` (120 s) are only there
  for it and its smoother's start, and its last ``OVERLAP_S`` give the smoother the future the
  whole-recording smoother had. When the later window commits too late for its seam (the arm
  rested at its start), the seam moves later, as far as ``SEAM_FUTURE_S`` before the earlier
  window's end; a seam where the later window still had not committed before the blend is
  counted (``unsettled_seams``);
- a 6D filter's heading is arbitrary, and the estimates of two windows differ by a rotation about
  the vertical (constrained: one angle for both segments, so the elbow angles are untouched;
  free: one per segment). Each window is turned by the circular mean of its heading difference
  to the joined estimate over ``ALIGN_S`` around the seam, then the two are blended (slerp, the
  weight going linearly from the earlier window to the later) over ``BLEND_S`` around it, so
  there is no step at a seam;
- the elbow angles and adduction are computed from the joined quaternions (``core.kinematics``,
  the same definitions ``core.estimate_arm`` uses).

A window whose constrained estimate never committed (the arm too still for its whole length)
leaves its kept part of the constrained estimate NaN, as a whole stretch that never did.
``seam_max_deg``: the largest angle between the two windows' relative (elbow) orientations over
the blends: how far two estimates of the same samples disagreed where they were joined.

Peak memory is that of one window (``WINDOW_S + 2 * OVERLAP_S`` = 14 min, ~350 MB for the joint
filter) plus the output arrays; the agreement with the whole-stretch estimate is measured in
tests/app/processing/test_windowed.py and docs/methods/long-recordings.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

import core
from app.processing.results import heading_correction_deg
from app.session.streamed import give_back_memory
from core import kinematics

__all__ = [
    "ALIGN_S",
    "BLEND_S",
    "OVERLAP_S",
    "SEAM_FUTURE_S",
    "WINDOW_S",
    "RunEstimate",
    "estimate_run",
    "estimate_stretch",
    "joined_angles",
    "window_bounds",
]

WINDOW_S = 600.0  #: the kept part of each window (s)
OVERLAP_S = 120.0  #: each window starts this long before its kept part and ends this long after
ALIGN_S = 30.0  #: a window's heading is matched to the joined estimate over this long (s)
BLEND_S = 10.0  #: two windows are blended over this long around their seam (s)
#: a seam moved later (a window committed late) keeps this much of the earlier window after it
SEAM_FUTURE_S = 15.0


@dataclass(frozen=True)
class RunEstimate:
    """The fields of ``core.ArmResult`` that processing uses, for a stretch estimated in windows
    (same shapes and conventions), and what the joining found."""

    upper_quat: np.ndarray  # (N, 4) segment -> global [w, x, y, z]
    fore_quat: np.ndarray
    adduction_deg: np.ndarray | None  # (N,); None when joined into given arrays (``out``)
    elbow_deg: np.ndarray | None  # (N, 3) flexion, carrying, pronation; None likewise
    align_index: int  # first sample of the first window that committed (-1: none did)
    settled_index: int  # that window's settled sample (-1: several hypotheses remained)
    committed_index: int
    windows: int
    unsettled_seams: int  # seams where the later window committed after its blend began
    seam_max_deg: float  # largest relative-orientation difference of two windows in a blend
    seams: tuple[int, ...] = ()  # the samples where two windows were joined (blend centres)


def window_bounds(n: int, rate_hz: float, window_s: float = WINDOW_S) -> np.ndarray:
    """Boundaries [0, ..., n] of the kept parts: about ``window_s`` each, equal lengths."""
    w = max(1, round(window_s * rate_hz))
    k = max(1, round(n / w))
    return np.round(np.linspace(0, n, k + 1)).astype(np.int64)


def needs_windows(n: int, rate_hz: float, window_s: float, overlap_s: float) -> bool:
    """Whether a stretch of ``n`` samples is long enough to be estimated in windows."""
    return n > round((window_s + 2.0 * overlap_s) * rate_hz)


def estimate_run(
    upper_acc: np.ndarray,
    upper_gyr: np.ndarray,
    fore_acc: np.ndarray,
    fore_gyr: np.ndarray,
    rate_hz: float,
    *,
    window_s: float | None = None,
    overlap_s: float | None = None,
    on_window: Callable[[int], object] | None = None,
    **kwargs,
):
    """``core.estimate_arm`` of one gap-free stretch (same arguments), in windows when it is
    longer than ``window_s + 2 * overlap_s`` and ``offline`` (a ``RunEstimate``), else in one
    piece (the ``core.ArmResult``). Online processing is causal already and not windowed.
    ``window_s``, ``overlap_s``: default ``WINDOW_S``, ``OVERLAP_S``; ``on_window(m)`` is
    called after each window with the number of samples it kept (for a progress bar)."""

    def samples(a: int, b: int) -> Samples4:
        return upper_acc[a:b], upper_gyr[a:b], fore_acc[a:b], fore_gyr[a:b]

    return estimate_stretch(
        samples,
        upper_acc.shape[0],
        rate_hz,
        window_s=window_s,
        overlap_s=overlap_s,
        on_window=on_window,
        **kwargs,
    )


#: (upper acc, upper gyr, forearm acc, forearm gyr) of samples a..b-1 of a stretch
Samples4 = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def estimate_stretch(
    samples: Callable[[int, int], Samples4],
    n: int,
    rate_hz: float,
    *,
    window_s: float | None = None,
    overlap_s: float | None = None,
    on_window: Callable[[int], object] | None = None,
    out: tuple[np.ndarray, np.ndarray] | None = None,
    **kwargs,
):
    """``estimate_run`` of a stretch of ``n`` samples whose signals ``samples(a, b)`` gives
    piece by piece (each window asks for its own samples only). ``out``: (upper, forearm)
    (n, 4) arrays (any float dtype, e.g. float32 views of a trial's results) the windows are
    joined into; the ``RunEstimate``'s quaternions are then those arrays and its angles are
    not computed (``elbow_deg``, ``adduction_deg`` None: ``joined_angles`` computes them a block
    at a time). Without ``out`` the result is as ``estimate_run``'s."""
    window_s = WINDOW_S if window_s is None else window_s
    overlap_s = OVERLAP_S if overlap_s is None else overlap_s
    if not kwargs.get("offline") or not needs_windows(n, rate_hz, window_s, overlap_s):
        return core.estimate_arm(*samples(0, n), rate_hz, **kwargs)
    side = kwargs.get("side", "right")
    constrained = kwargs.get("adduction_std_deg") is not None
    bounds = window_bounds(n, rate_hz, window_s)
    o = round(overlap_s * rate_hz)
    half_blend = max(1, round(BLEND_S * rate_hz / 2))
    half_align = max(half_blend, round(ALIGN_S * rate_hz / 2))
    if out is None:
        qu, qf = np.full((n, 4), np.nan), np.full((n, 4), np.nan)
    else:
        qu, qf = out
        qu[:], qf[:] = np.nan, np.nan
    align = settled = committed = -1
    unsettled = 0
    seam_max = 0.0
    seams: list[int] = []
    prev_w1 = 0
    for k in range(bounds.size - 1):
        a, b = int(bounds[k]), int(bounds[k + 1])
        w0, w1 = max(0, a - o), min(n, b + o)
        r = core.estimate_arm(*samples(w0, w1), rate_hz, **kwargs)
        if on_window is not None:
            on_window(b - a)
        cu, cf = np.array(r.upper_quat, float), np.array(r.fore_quat, float)
        ok = True
        if constrained and int(r.align_index) < 0:
            cu[:], cf[:] = np.nan, np.nan  # never committed: no constrained estimate here
            ok = False
        elif constrained and align < 0:
            align = max(a, w0 + int(r.align_index))
            settled = w0 + int(r.settled_index) if r.settled_index >= 0 else -1
            committed = w0 + int(r.committed_index) if r.committed_index >= 0 else -1
        elif not constrained and align < 0:
            align = 0
        if k == 0:
            qu[w0:w1], qf[w0:w1] = cu, cf
            prev_w1 = w1
            del r, cu, cf
            give_back_memory()
            continue
        if ok and constrained and r.committed_index >= 0:
            # the seam moves later (at most to SEAM_FUTURE_S before the previous window's end)
            # when this window's bank committed too late for it
            latest = prev_w1 - half_align - round(SEAM_FUTURE_S * rate_hz)
            a = int(max(a, min(latest, w0 + r.committed_index + half_blend + 1)))
        s0, s1 = a - half_blend, a + half_blend  # the blend (global samples)
        if ok and constrained and (r.committed_index < 0 or w0 + r.committed_index >= s0):
            unsettled += 1
        prev_w1 = w1
        seams.append(a)
        ref = slice(a - half_align, a + half_align)
        loc = slice(ref.start - w0, ref.stop - w0)
        pu, pf = np.asarray(qu[ref], float), np.asarray(qf[ref], float)
        if constrained:  # one turn for both segments: the elbow angles stay as estimated
            psi = _mean_heading(np.concatenate([pu, pf]), np.concatenate([cu[loc], cf[loc]]))
            cu, cf = _turn(cu, psi), _turn(cf, psi)
        else:
            cu = _turn(cu, _mean_heading(pu, cu[loc]))
            cf = _turn(cf, _mean_heading(pf, cf[loc]))
        cu = _same_hemisphere(np.asarray(qu[a], float), cu, a - w0)
        cf = _same_hemisphere(np.asarray(qf[a], float), cf, a - w0)
        bl = slice(s0 - w0, s1 - w0)
        bu, bf = np.asarray(qu[s0:s1], float), np.asarray(qf[s0:s1], float)
        seam_max = max(seam_max, _relative_difference_max(bu, bf, cu[bl], cf[bl]))
        wgt = (np.arange(s1 - s0) + 0.5) / (s1 - s0)
        qu[s0:s1] = _blend(bu, cu[bl], wgt)
        qf[s0:s1] = _blend(bf, cf[bl], wgt)
        qu[s1:w1], qf[s1:w1] = cu[s1 - w0 :], cf[s1 - w0 :]
        del r, cu, cf
        give_back_memory()  # the filter's freed arrays, before the next window's
    elbow = add = None
    if out is None:
        elbow, add = np.full((n, 3), np.nan), np.full(n, np.nan)
        joined_angles(qu, qf, side, elbow, add)
    return RunEstimate(
        upper_quat=qu,
        fore_quat=qf,
        adduction_deg=add,
        elbow_deg=elbow,
        align_index=align,
        settled_index=settled,
        committed_index=committed,
        windows=bounds.size - 1,
        unsettled_seams=unsettled,
        seam_max_deg=seam_max,
        seams=tuple(seams),
    )


ANGLE_BLOCK = 1 << 18  #: samples whose angles are computed at once by ``joined_angles``


def joined_angles(
    qu: np.ndarray, qf: np.ndarray, side: str, elbow: np.ndarray, adduction: np.ndarray
) -> None:
    """The ISB elbow angles (deg, (N, 3)) and adduction (deg, (N,)) of joined quaternions
    (``core.kinematics``, the definitions ``core.estimate_arm`` uses) into ``elbow`` and
    ``adduction``, ``ANGLE_BLOCK`` samples at a time; NaN where a quaternion is."""
    for a in range(0, qu.shape[0], ANGLE_BLOCK):
        u = np.asarray(qu[a : a + ANGLE_BLOCK], float)
        f = np.asarray(qf[a : a + ANGLE_BLOCK], float)
        fin = np.isfinite(u).all(axis=1) & np.isfinite(f).all(axis=1)
        e = np.full((u.shape[0], 3), np.nan)
        g = np.full(u.shape[0], np.nan)
        if fin.any():
            e[fin] = kinematics.elbow_angles_deg(u[fin], f[fin], side=side)
            g[fin] = kinematics.adduction_deg(u[fin], f[fin], side=side)
        elbow[a : a + ANGLE_BLOCK] = e
        adduction[a : a + ANGLE_BLOCK] = g


def _mean_heading(q_ref: np.ndarray, q: np.ndarray) -> float:
    """Circular mean (rad) of the heading of q_ref ⊗ q⁻¹ over the rows where both are finite
    (0 when there are none: the window keeps its own, arbitrary heading)."""
    ok = np.isfinite(q_ref).all(axis=1) & np.isfinite(q).all(axis=1)
    if not ok.any():
        return 0.0
    h = np.radians(heading_correction_deg(q_ref[ok], q[ok]))
    return float(math.atan2(np.mean(np.sin(h)), np.mean(np.cos(h))))


def _turn(q: np.ndarray, psi: float) -> np.ndarray:
    """Rz(psi) ⊗ q for (N, 4) [w, x, y, z] (NaN rows stay NaN)."""
    c, s = math.cos(psi / 2), math.sin(psi / 2)
    w, x, y, z = q.T
    return np.stack([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w], axis=1)


def _same_hemisphere(q_prev: np.ndarray, q: np.ndarray, i: int) -> np.ndarray:
    """``q`` negated when its row ``i`` is on the other side of the quaternion sphere than
    ``q_prev`` (the same rotations; no sign flip at the seam)."""
    d = float(np.dot(q_prev, q[i]))
    return -q if d < 0 else q


def _blend(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Per-row slerp from q0 (w = 0) to q1 (w = 1); where one side is NaN, the other."""
    out = np.where(np.isfinite(q0).all(axis=1)[:, None], q0, q1)
    ok = np.isfinite(q0).all(axis=1) & np.isfinite(q1).all(axis=1)
    if ok.any():
        r0 = Rotation.from_quat(q0[ok], scalar_first=True)
        r1 = Rotation.from_quat(q1[ok], scalar_first=True)
        step = Rotation.from_rotvec((r0.inv() * r1).as_rotvec() * w[ok][:, None])
        b = (r0 * step).as_quat(scalar_first=True)
        b[np.sum(b * q0[ok], axis=1) < 0] *= -1.0
        out[ok] = b
    return out


def _relative_difference_max(pu, pf, cu, cf) -> float:
    """Largest angle (deg) between the relative orientations upper⁻¹ ⊗ forearm of two
    estimates of the same samples (0 when they share no finite sample)."""
    ok = np.isfinite(pu).all(1) & np.isfinite(pf).all(1) & np.isfinite(cu).all(1)
    ok &= np.isfinite(cf).all(1)
    if not ok.any():
        return 0.0
    rel_p = kinematics.relative_quat(pu[ok], pf[ok])
    rel_c = kinematics.relative_quat(cu[ok], cf[ok])
    d = Rotation.from_quat(rel_p, scalar_first=True).inv() * Rotation.from_quat(
        rel_c, scalar_first=True
    )
    return float(np.degrees(d.magnitude()).max())
