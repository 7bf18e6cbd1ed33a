"""Functional sensor-to-segment calibration: the elbow's axes from how the joint moves.

The paper's calibration (eqs. 2–5, ``core.calibration``) takes each axis from one movement done
as instructed, so every execution error (a shoulder that turns along with the pronation, an
abduction plane 5° off) goes straight into R_SF. Here the two axes the elbow constraint needs
are estimated from the relative angular velocity of both IMUs (``core.joint_axes``):

- the pronation axis y_F (fixed in the forearm) from the pronation/supination recording with
  both sensors, free of the upper arm's motion (``functional_forearm_axis``);
- the flexion axis x_U (fixed in the upper arm), perpendicular to the humerus' long axis y_U of
  the endo/exorotation, from any recording in which the elbow flexes: the calibration movements
  hardly flex it, the task trials do (``refine_calibration``; ``functional_flexion_axis``).

What movement cannot tell stays with the protocol: the humerus long axis y_U (endo/exorotation,
eq. 2) and the forearm's twist about y_F (palm-down pose, eq. 3, orthogonalised by eq. 4).

Priors of the eqs. 2–5 axes (used to weigh them against a functional estimate and to judge a
disagreement): the flexion axis' azimuth about y_U from eq. 5 has 1σ ``EQ5_AZIMUTH_STD_DEG`` (the
abduction plane of a careful subject is off by a few degrees; 5° = 1σ); the pronation axis from
eq. 2 has 1σ ``EQ2_AXIS_STD_DEG`` (the upper arm and the carrying angle move with the
pronation). See docs/methods/functional-calibration.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from core.errors import InputError
from core.joint_axes import AxisFit, JointTrial, fit_elbow_axes
from core.kinematics import check_side
from core.orientation import estimate_orientation

__all__ = [
    "EQ2_AXIS_STD_DEG",
    "EQ5_AZIMUTH_STD_DEG",
    "AxisChange",
    "Refinement",
    "functional_flexion_axis",
    "functional_forearm_axis",
    "joint_trial",
    "refine_calibration",
]

EQ5_AZIMUTH_STD_DEG = 5.0
EQ2_AXIS_STD_DEG = 2.0
#: a functional axis is used only with a 1σ uncertainty at most this (deg)
MAX_STD_DEG = 1.0
#: ... and when it lies within this many combined σ of the calibration's axis
MAX_DISAGREEMENT_SIGMA = 3.0
#: heading-offset knot spacing for task trials (s): the two 6D headings drift apart slowly
TASK_KNOT_S = 10.0


def joint_trial(
    upper_acc: np.ndarray,
    upper_gyr: np.ndarray,
    fore_acc: np.ndarray,
    fore_gyr: np.ndarray,
    rate_hz: float,
    name: str = "",
) -> JointTrial:
    """Both IMUs of one recording (m/s², rad/s, sensor coordinates, same samples) made ready for
    ``core.joint_axes``: 6D orientations from the offline orientation filter, angular rates
    minus the filter's gyro offset estimate."""
    arrays = [np.asarray(a, dtype=np.float64) for a in (upper_acc, upper_gyr, fore_acc, fore_gyr)]
    shapes = {a.shape for a in arrays}
    if len(shapes) != 1 or arrays[0].ndim != 2 or arrays[0].shape[1] != 3:
        raise InputError(
            f"{name or 'recording'}: both sensors' acc and gyr must be (N, 3) arrays of the same "
            f"samples, got shapes {[a.shape for a in arrays]}"
        )
    if arrays[0].shape[0] < 2 * rate_hz:
        raise InputError(f"{name or 'recording'}: needs at least 2 s of samples")
    ou = estimate_orientation(arrays[0], arrays[1], rate_hz, offline=True)
    of = estimate_orientation(arrays[2], arrays[3], rate_hz, offline=True)
    return JointTrial(
        ou.quat, of.quat, arrays[1] - ou.gyro_bias, arrays[3] - of.gyro_bias, rate_hz, name
    )


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _angle(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(_unit(a) @ _unit(b), -1.0, 1.0))))


def _fit_figures(fit: AxisFit, prefix: str) -> dict[str, float]:
    return {
        f"{prefix}_flexion_path_deg": round(fit.flexion_path_deg, 1),
        f"{prefix}_pronation_path_deg": round(fit.pronation_path_deg, 1),
        f"{prefix}_flexion_rms_dps": round(fit.flexion_rms_dps, 2),
        f"{prefix}_pronation_rms_dps": round(fit.pronation_rms_dps, 2),
        f"{prefix}_condition": round(fit.condition, 1),
        f"{prefix}_residual_dps": round(fit.residual_dps, 3),
        f"{prefix}_carrying_rate_flexion": round(fit.carrying_rate[0], 4),
        f"{prefix}_carrying_rate_pronation": round(fit.carrying_rate[1], 4),
    }


def functional_forearm_axis(
    trial: JointTrial, y_eq2: np.ndarray, *, flexion_axis: np.ndarray | None = None
) -> tuple[AxisFit, dict[str, float], str | None]:
    """Pronation axis y_F (forearm sensor coordinates) from a pronation/supination recording
    with both IMUs. Returns the fit, quality figures (``y_*``) and the reason it must not be
    used (None when it can): too uncertain, or far from eq. 2's axis."""
    fit = fit_elbow_axes([trial], flexion_axis, y_eq2)
    moved = _angle(fit.j2, y_eq2)
    q = {
        "y_functional_std_deg": round(fit.j2_std_deg, 3),
        "y_moved_deg": round(moved, 3),
        **_fit_figures(fit, "functional"),
    }
    reason = None
    if not np.isfinite(fit.j2_std_deg) or fit.j2_std_deg > MAX_STD_DEG:
        reason = (
            f"the pronation axis from both sensors is too uncertain ({fit.j2_std_deg:.2f}° 1σ, at "
            f"most {MAX_STD_DEG:.1f}°; pronation turned {fit.pronation_path_deg:.0f}° in all): "
            "eq. 2's axis is used"
        )
    elif moved > MAX_DISAGREEMENT_SIGMA * np.hypot(fit.j2_std_deg, EQ2_AXIS_STD_DEG):
        reason = (
            f"the pronation axis from both sensors is {moved:.1f}° from eq. 2's, more than "
            f"{MAX_DISAGREEMENT_SIGMA:.0f}σ of both: the recording does not fit a 2-DoF elbow "
            "(sensors swapped, or moving on the skin?): eq. 2's axis is used"
        )
    return fit, q, reason


def _azimuth(x: np.ndarray, x_ref: np.ndarray, y: np.ndarray) -> float:
    """Signed angle (rad) of x about y from x_ref (both projected perpendicular to y)."""
    y = _unit(y)
    a = _unit(x - (x @ y) * y)
    b = _unit(x_ref - (x_ref @ y) * y)
    return float(np.arctan2(np.cross(b, a) @ y, a @ b))


def _rotate_about(v: np.ndarray, axis: np.ndarray, ang: float) -> np.ndarray:
    k = _unit(axis)
    return v * np.cos(ang) + np.cross(k, v) * np.sin(ang) + k * (k @ v) * (1 - np.cos(ang))


@dataclass(frozen=True)
class FlexionEstimate:
    """Flexion axis azimuth about y_U: the functional estimate, how it combines with the
    calibration's, and why it was (not) used."""

    x_axis: np.ndarray  # (3,) the flexion axis to use, upper sensor coordinates
    accepted: bool
    moved_deg: float  # signed azimuth change from the calibration's x_U
    std_deg: float  # 1σ of the functional azimuth
    combined_std_deg: float
    reason: str
    fit: AxisFit | None


def functional_flexion_axis(
    trials: Sequence[JointTrial],
    upper_rotation: np.ndarray,
    fore_rotation: np.ndarray,
    *,
    calibration_std_deg: float = EQ5_AZIMUTH_STD_DEG,
    knot_s: float = TASK_KNOT_S,
) -> FlexionEstimate:
    """Flexion axis x_U (upper sensor coordinates) from recordings in which the elbow flexes,
    kept perpendicular to the calibration's y_U, with the calibration's pronation axis y_F.

    The functional azimuth a_f (1σ s_f) and the calibration's a_c (1σ s_c) are combined by
    their inverse variances when s_f ≤ ``MAX_STD_DEG`` and |a_f − a_c| ≤ 3·√(s_f² + s_c²)."""
    ru, rf = np.asarray(upper_rotation, float), np.asarray(fore_rotation, float)
    x_c, y_u = ru[:, 0], ru[:, 1]
    fit = fit_elbow_axes(
        list(trials), x_c, rf[:, 1], j1_perpendicular_to=y_u, fit_j2=False, knot_s=knot_s
    )
    a_f = _azimuth(fit.j1, x_c, y_u)
    s_f = fit.j1_std_deg
    s_c = float(calibration_std_deg)
    d = float(np.degrees(a_f))
    if not np.isfinite(s_f) or s_f > MAX_STD_DEG:
        return FlexionEstimate(
            x_c,
            False,
            0.0,
            s_f,
            s_c,
            f"not enough flexion: the flexion axis from the motion is uncertain ({s_f:.2f}° 1σ, "
            f"at most {MAX_STD_DEG:.1f}°; the elbow flexed {fit.flexion_path_deg:.0f}° in all, "
            f"condition {fit.condition:.0f}): the calibration's axis is kept",
            fit,
        )
    lim = MAX_DISAGREEMENT_SIGMA * float(np.hypot(s_f, s_c))
    if abs(d) > lim:
        return FlexionEstimate(
            x_c,
            False,
            0.0,
            s_f,
            s_c,
            f"the flexion axis from the motion is {abs(d):.1f}° from the calibration's, more than "
            f"{MAX_DISAGREEMENT_SIGMA:.0f}σ of both ({lim:.1f}°): the calibration's axis is kept "
            "(the elbow moved unlike a 2-DoF joint, or the sensors were swapped or slipped)",
            fit,
        )
    w_f, w_c = 1.0 / max(s_f, 1e-6) ** 2, 1.0 / max(s_c, 1e-6) ** 2
    a = np.radians(d) * w_f / (w_f + w_c)
    s = float(np.sqrt(1.0 / (w_f + w_c)))
    x_new = _rotate_about(_unit(x_c - (x_c @ _unit(y_u)) * _unit(y_u)), y_u, a)
    return FlexionEstimate(
        x_new,
        True,
        float(np.degrees(a)),
        s_f,
        s,
        f"accepted: the elbow flexed {fit.flexion_path_deg:.0f}° in all, the axis from the motion "
        f"has {s_f:.2f}° 1σ against {s_c:.1f}° of the calibration's",
        fit,
    )


@dataclass(frozen=True)
class AxisChange:
    """What refinement did to one axis: how far it moved it (deg), the 1σ of the estimate from
    the motion (deg, NaN when not estimated), whether it was used, and why."""

    moved_deg: float
    std_deg: float
    accepted: bool
    reason: str

    def as_dict(self) -> dict:
        return {
            "moved_deg": round(self.moved_deg, 3),
            "std_deg": None if not np.isfinite(self.std_deg) else round(self.std_deg, 3),
            "accepted": self.accepted,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class Refinement:
    """Result of :func:`refine_calibration`: the new R_SF of both sensors and per axis
    (``flexion`` x_U, ``pronation`` y_F, ``long_axis`` y_U, ``forearm_twist``) what happened."""

    upper_rotation: np.ndarray
    fore_rotation: np.ndarray
    axes: dict[str, AxisChange]
    figures: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "upper_rotation": np.asarray(self.upper_rotation).tolist(),
            "fore_rotation": np.asarray(self.fore_rotation).tolist(),
            "axes": {k: v.as_dict() for k, v in self.axes.items()},
            "figures": dict(self.figures),
        }


def _frame_from(y: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """[x y z] with y kept, x = x_hint made perpendicular to y, z = x × y."""
    y = _unit(y)
    x = _unit(x_hint - (x_hint @ y) * y)
    return np.column_stack([x, y, np.cross(x, y)])


def _as_list(a) -> list[np.ndarray]:
    if isinstance(a, np.ndarray):
        return [a]
    return [np.asarray(x, dtype=np.float64) for x in a]


def refine_calibration(
    upper_acc,
    upper_gyr,
    fore_acc,
    fore_gyr,
    rate_hz: float,
    *,
    upper_rotation: np.ndarray,
    fore_rotation: np.ndarray,
    side: str = "right",
    flexion_std_deg: float = EQ5_AZIMUTH_STD_DEG,
    pronation_std_deg: float = EQ2_AXIS_STD_DEG,
) -> Refinement:
    """Refine R_SF of both sensors from task trials (e.g. eating, morning routines).

    Args:
        upper_acc, upper_gyr, fore_acc, fore_gyr: (N, 3) arrays (m/s², rad/s, sensor
            coordinates) of one trial, or sequences of them, one per trial (same N per trial
            across the four).
        rate_hz: sampling rate (Hz).
        upper_rotation, fore_rotation: the calibration's R_SF (3, 3).
        side: "right" or "left" (the axes' signs follow the given rotations, so both work).
        flexion_std_deg, pronation_std_deg: 1σ of the calibration's flexion axis azimuth about
            y_U and of its pronation axis (defaults: eqs. 2–5 priors; pass the functional
            calibration's figures when it was used).

    Returns:
        ``Refinement``: new rotations and per axis (``flexion``, ``pronation``, ``long_axis``,
        ``forearm_twist``) the change, its 1σ and the reason it was accepted or rejected.
        The long axis y_U and the forearm's twist about y_F are not observable from elbow motion
        and are kept.
    """
    check_side(side)
    ru = _check_rot(upper_rotation, "upper_rotation")
    rf = _check_rot(fore_rotation, "fore_rotation")
    lists = [_as_list(a) for a in (upper_acc, upper_gyr, fore_acc, fore_gyr)]
    if len({len(x) for x in lists}) != 1:
        raise InputError("refine_calibration: give the same number of trials for all four signals")
    trials = [
        joint_trial(ua, ug, fa, fg, rate_hz, f"trial {k + 1}")
        for k, (ua, ug, fa, fg) in enumerate(zip(*lists, strict=True))
    ]
    flex = functional_flexion_axis(trials, ru, rf, calibration_std_deg=flexion_std_deg)
    new_u = _frame_from(ru[:, 1], flex.x_axis) if flex.accepted else ru.copy()
    axes = {
        "flexion": AxisChange(
            flex.moved_deg if flex.accepted else 0.0, flex.std_deg, flex.accepted, flex.reason
        )
    }
    # the pronation axis from the tasks, with the (refined) flexion axis; the calibration's
    # (from the pronation movement) is normally the better one: used only when more precise
    pfit = fit_elbow_axes(
        trials, new_u[:, 0], rf[:, 1], j1_perpendicular_to=new_u[:, 1], knot_s=TASK_KNOT_S
    )
    d_p = _angle(pfit.j2, rf[:, 1])
    s_p = pfit.j2_std_deg
    lim = MAX_DISAGREEMENT_SIGMA * float(np.hypot(s_p, pronation_std_deg))
    new_f = rf.copy()
    if not np.isfinite(s_p) or s_p >= pronation_std_deg or s_p > MAX_STD_DEG:
        why = (
            f"kept: the axis from the motion ({s_p:.2f}° 1σ, {d_p:.2f}° away) is not more precise "
            f"than the calibration's ({pronation_std_deg:.2f}° 1σ)"
        )
        pron = AxisChange(0.0, s_p, False, why)
    elif d_p > lim:
        why = (
            f"kept: the axis from the motion is {d_p:.1f}° from the calibration's, more than "
            f"{MAX_DISAGREEMENT_SIGMA:.0f}σ of both ({lim:.1f}°)"
        )
        pron = AxisChange(0.0, s_p, False, why)
    else:
        w_f, w_c = 1.0 / s_p**2, 1.0 / pronation_std_deg**2
        y_new = _unit(rf[:, 1] + (w_f / (w_f + w_c)) * (_unit(pfit.j2) - rf[:, 1]))
        # keep the twist: z as close to the calibration's palm-down z as y allows (eq. 4 form)
        x = _unit(np.cross(y_new, rf[:, 2]))
        new_f = np.column_stack([x, y_new, np.cross(x, y_new)])
        pron = AxisChange(
            _angle(y_new, rf[:, 1]),
            s_p,
            True,
            f"accepted: the axis from the motion has {s_p:.2f}° 1σ against "
            f"{pronation_std_deg:.2f}° of the calibration's",
        )
    axes["pronation"] = pron
    axes["long_axis"] = AxisChange(
        0.0, float("nan"), False, "kept: the humerus long axis is not observable from elbow motion"
    )
    axes["forearm_twist"] = AxisChange(
        0.0, float("nan"), False, "kept: the forearm's twist about y_F needs the palm-down pose"
    )
    figures = {**_fit_figures(flex.fit, "flexion"), "trials": float(len(trials))}
    return Refinement(new_u, new_f, axes, figures)


def _check_rot(m, name: str) -> np.ndarray:
    r = np.asarray(m, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise InputError(f"{name}: expected a (3, 3) rotation matrix (R_SF), got {r.shape}")
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise InputError(f"{name}: not a rotation matrix (columns must be orthonormal, det +1)")
    return r
