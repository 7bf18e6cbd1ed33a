"""Sensor-to-segment calibration (Luinge, Veltink & Baten 2007, section 2.1), done robustly.

Result: R_SF (3, 3) whose columns are the segment's x, y, z axes in sensor coordinates (eq. 1),
so that v_sensor = R_SF · v_segment. Segment frames as in ``core.kinematics``: y along the
segment pointing proximal, z dorsal, x = y × z (lateral for a right arm, medial for a left arm).

Forearm (``calibrate_forearm``): upper arm vertical, elbow flexed 90°, palm down and still at the
start and the end, pronation/supination any number of times.

- y: principal direction of the (bias-free) angular velocity over *all* movement samples. Its sign
  comes from the first movement, which from palm down can only be a supination: a right forearm
  supinates about -y (pronation is positive about +y, eq. 2 as printed); a left forearm, mirrored,
  supinates about +y.
- z⁻: the accelerometer (specific force, pointing up) averaged over the still start and end,
  normalised: with the palm down the dorsal z axis points up (eq. 3: z⁻ = -g, g = gravity).

Upper arm (``calibrate_upper_arm``): endo/exorotation with the elbow on a table gives y (the
principal axis again); abduction with the elbow flexed 90°, still at start and end of every
repetition, gives z⁻ from the accelerometer in the still phases (eq. 5).

- y's sign: y points up while the arm hangs at the start of the abduction (its first still
  phase, which must be the anatomical pose; taken by position, not by its gravity's closeness
  to y). y must lie within ``hanging_tilt_deg`` of that gravity, or the endo/exorotation was
  about the wrong axis (e.g. a shoulder flexion): checked before any abduction figure.
- Eq. 5's sign: abduction is a positive rotation about +z for a right arm, and then
  a_hanging × a_abducted points along **-z** (a = accelerometer reading, up; the same holds for
  the paper's gravity vectors g = -a). So the printed eq. 5, g_start × g_end, gives -z for a right
  arm; we use z⁻ = a_abducted × a_hanging (right) and a_hanging × a_abducted (left, mirrored),
  for every pair of still phases around a raise or a lowering, averaged. ``tests/test_calibration``
  checks this sign on the simulator.

Both: eq. 4 orthogonalisation, x = y × z⁻ / |y × z⁻|, z = x × y (the printed ``(y × z⁻) × y⁻`` read
as ``(y × z⁻) × y``): y, the better-measured axis, is kept exactly.

Quality figures (``result.quality``) and the limits that raise ``CalibrationError`` (``LIMITS``):
see ``Limits``. Errors carry ``.figure``, ``.value`` and ``.limit`` and say what to redo.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from core.calib_motion import (
    MOVING_GYR,
    STILL_WINDOW_S,
    RotationFit,
    angle_deg,
    axis_angle_deg,
    check_imu,
    count_repetitions,
    fit_rotation,
    is_still,
    principal_axis,
    still_bias,
    still_mask,
    still_phases,
)
from core.errors import CalibrationError, InputError
from core.kinematics import check_side

__all__ = [
    "LIMITS",
    "CalibrationResult",
    "Limits",
    "calibrate_forearm",
    "calibrate_upper_arm",
    "check_rotation_axis",
    "count_repetitions",
    "is_still",
    "orthogonalise",
    "still_mask",
    "still_phases",
]


@dataclass(frozen=True)
class Limits:
    """Limits of the quality figures; a recording outside them raises ``CalibrationError``."""

    still_s: float = 0.5  # still phase needed at start and end (s)
    forearm_rotation_deg: float = 30.0  # median pronation/supination stroke, at least
    upper_rotation_deg: float = 20.0  # median endo/exorotation stroke, at least
    abduction_deg: float = 30.0  # median change of inclination per abduction, at least
    planarity: float = 0.85  # share of the angular velocity energy along the axis, at least
    axis_spread_deg: float = 8.0  # RMS angle between repetition axes and the mean, at most
    yz_angle_tolerance_deg: float = 30.0  # |90° - angle(y, z⁻)| at most, forearm
    upper_yz_angle_tolerance_deg: float = 20.0  # same for the upper arm
    start_end_gravity_deg: float = 20.0  # palm-down gravity at start vs end, at most
    hanging_tilt_deg: float = 25.0  # y vs vertical while the arm hangs (abduction), at most
    abduction_gyro_deg: float = 15.0  # gravity-derived z⁻ vs gyro axis of the abduction, at most
    abduction_axis_to_y_deg: float = 45.0  # gyro axis of the abduction vs y, at least
    repetitions: int = 1  # at least


LIMITS = Limits()


@dataclass(frozen=True)
class CalibrationResult:
    """R_SF of one sensor and the figures that say how well the movements were done."""

    rotation: np.ndarray  # (3, 3) R_SF, columns: segment x, y, z in sensor coordinates
    quality: dict[str, float]
    segment: str  # "forearm" or "upper_arm"
    side: str
    gyro_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s, from still phases
    #: how R_SF was found: "eqs. 2-5", or which axis came from the functional estimate
    method: str = "eqs. 2-5"
    #: why the functional estimate was (not) used, in words
    notes: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        """JSON-friendly form: rotation as nested lists, quality figures, segment, side."""
        d = asdict(self)
        d["rotation"] = np.asarray(self.rotation).tolist()
        d["gyro_bias"] = np.asarray(self.gyro_bias).tolist()
        d["notes"] = list(self.notes)
        return d


def orthogonalise(y: np.ndarray, z_minus: np.ndarray) -> np.ndarray:
    """Eq. 4: R_SF = [x y z] with x = y × z⁻ (normalised), z = x × y; y is kept (normalised).

    Raises CalibrationError when y and z⁻ are (nearly) parallel."""
    y = np.asarray(y, dtype=np.float64)
    zm = np.asarray(z_minus, dtype=np.float64)
    ny = np.linalg.norm(y)
    if ny == 0 or not np.isfinite(ny):
        raise InputError("y: expected a non-zero finite axis")
    y = y / ny
    x = np.cross(y, zm)
    nx = np.linalg.norm(x)
    if nx < 1e-3 * max(np.linalg.norm(zm), 1e-12):
        raise CalibrationError(
            "the measured y and z axes are parallel, so no frame can be built: redo the "
            "movements as instructed",
            figure="yz_angle_deg",
            value=angle_deg(y, zm) if np.linalg.norm(zm) > 0 else 0.0,
            limit=90.0,
        )
    x /= nx
    z = np.cross(x, y)
    return np.column_stack([x, y, z])


def _side_sign(side: str) -> float:
    check_side(side)
    return 1.0 if side == "right" else -1.0


@dataclass
class _Trial:
    """A calibration recording split into its still start/end and movement."""

    acc: np.ndarray
    gyr: np.ndarray
    rate: float
    phases: list[tuple[int, int]]  # the still phases' cores (edges trimmed), sample ranges
    still_start_s: float
    still_end_s: float
    bias: np.ndarray
    still_gyro_dps: float  # RMS of |ω - bias| over the still phases (°/s)


def _split(acc, gyr, rate_hz, what: str, redo: str, limits: Limits, min_deg: float) -> _Trial:
    acc, gyr, rate = check_imu(acc, gyr, rate_hz, what)
    if acc is None:
        raise InputError(f"{what}: the accelerometer samples are needed")
    n = gyr.shape[0]
    phases, start, end = _still_ends(acc, gyr, rate, None)
    if start is not None:
        # second pass with the bias of the first: stricter, so slow movements are not "still"
        first = _cores(phases, n, rate)
        bias1 = still_bias(gyr, first)
        p2, s2, e2 = _still_ends(acc, gyr, rate, bias1)
        need = limits.still_s * rate
        if s2 and e2 and min(s2[1] - s2[0], e2[1] - e2[0]) >= need:
            phases, start, end = p2, s2, e2
    s0 = (start[1] - start[0]) / rate if start else 0.0
    s1 = (end[1] - end[0]) / rate if end else 0.0
    if len(phases) == 1 and start is not None and end is not None:
        raise CalibrationError(
            f"{what}: the sensor did not move at all: do the movement after the still start "
            "(if the other sensor moved instead, the sensors are swapped), and redo",
            figure="rotation_deg",
            value=0.0,
            limit=min_deg,
        )
    if s0 < limits.still_s:
        raise CalibrationError(
            f"{what}: not still at the start (still for {s0:.1f} s, need {limits.still_s:.1f} s):"
            f" hold {redo} still before you start moving, and redo",
            figure="still_start_s",
            value=s0,
            limit=limits.still_s,
        )
    if s1 < limits.still_s or end is start:
        raise CalibrationError(
            f"{what}: not still at the end (still for {s1:.1f} s, need {limits.still_s:.1f} s):"
            f" hold {redo} still when you have finished, and redo",
            figure="still_end_s",
            value=s1,
            limit=limits.still_s,
        )
    cores = _cores(phases, n, rate)
    still = np.zeros(n, dtype=bool)
    for a, b in cores:
        still[a:b] = True
    bias = gyr[still].mean(axis=0)
    level = float(np.degrees(np.sqrt(np.mean(np.sum((gyr[still] - bias) ** 2, axis=1)))))
    return _Trial(acc, gyr, rate, cores, s0, s1, bias, level)


def _still_ends(acc, gyr, rate, bias):
    """Still phases and those that start / end the recording (None if there is none)."""
    phases = still_phases(acc, gyr, rate, bias=bias)
    slack = round(0.1 * rate)
    n = gyr.shape[0]
    start = phases[0] if phases and phases[0][0] <= slack else None
    end = phases[-1] if phases and phases[-1][1] >= n - slack else None
    return phases, start, end


def _cores(phases: list[tuple[int, int]], n: int, rate: float) -> list[tuple[int, int]]:
    """Still phases without their edges, which may hold the slow start or end of a movement."""
    trim = round(STILL_WINDOW_S * rate)
    cores = []
    for a, b in phases:
        a2 = a if a == 0 else a + trim
        b2 = b if b == n else b - trim
        cores.append((a2, b2) if b2 - a2 >= max(2, round(0.1 * rate)) else (a, b))
    return cores


def _mean_dir(acc: np.ndarray, phase: tuple[int, int]) -> np.ndarray:
    a = acc[phase[0] : phase[1]].mean(axis=0)
    return a / np.linalg.norm(a)


def _check_fit(fit: RotationFit, what: str, movement: str, min_deg: float, limits: Limits):
    if fit.rotation_deg < min_deg:
        raise CalibrationError(
            f"{what}: too little rotation ({fit.rotation_deg:.0f}° per movement, need "
            f"{min_deg:.0f}°): {movement} further, and redo (if the other sensor moved, the "
            "sensors may be swapped)",
            figure="rotation_deg",
            value=fit.rotation_deg,
            limit=min_deg,
        )
    if fit.planarity < limits.planarity:
        raise CalibrationError(
            f"{what}: the rotation was not about one axis (planarity {fit.planarity:.2f}, need "
            f"{limits.planarity:.2f}): {movement} without moving the rest of the arm, and redo",
            figure="planarity",
            value=fit.planarity,
            limit=limits.planarity,
        )
    if fit.repetitions < limits.repetitions:
        raise CalibrationError(
            f"{what}: no complete repetition found ({fit.repetitions}): {movement} and back at "
            "least once, and redo",
            figure="repetitions",
            value=float(fit.repetitions),
            limit=float(limits.repetitions),
        )
    if fit.axis_spread_deg > limits.axis_spread_deg:
        raise CalibrationError(
            f"{what}: the repetitions disagree (axis spread {fit.axis_spread_deg:.1f}°, at most "
            f"{limits.axis_spread_deg:.0f}°): {movement} the same way every time, and redo",
            figure="axis_spread_deg",
            value=fit.axis_spread_deg,
            limit=limits.axis_spread_deg,
        )


def check_rotation_axis(
    gyr: np.ndarray,
    rate_hz: float,
    *,
    acc: np.ndarray | None = None,
    min_rotation_deg: float = LIMITS.upper_rotation_deg,
    limits: Limits = LIMITS,
) -> RotationFit:
    """Check a recording of a rotation about one axis (e.g. the endo/exorotation on its own);
    with ``acc`` also the still start and end. Returns the fit (``.as_dict()`` gives its
    figures, ``.axis`` the axis, sign of the first movement); raises CalibrationError."""
    if acc is not None:
        tr = _split(acc, gyr, rate_hz, "rotation", "the arm", limits, min_rotation_deg)
        fit = fit_rotation(tr.gyr, tr.rate, tr.bias)
    else:
        _, g, rate = check_imu(None, gyr, rate_hz, "rotation")
        fit = fit_rotation(g, rate, None)
    _check_fit(fit, "rotation", "rotate", min_rotation_deg, limits)
    return fit


def calibrate_forearm(
    acc: np.ndarray,
    gyr: np.ndarray,
    rate_hz: float,
    *,
    side: str = "right",
    limits: Limits = LIMITS,
    upper: tuple[np.ndarray, np.ndarray] | None = None,
    flexion_axis: np.ndarray | None = None,
) -> CalibrationResult:
    """R_SF of the forearm sensor from one pronation/supination recording.

    Args:
        acc: (N, 3) m/s² specific force, sensor frame; gyr: (N, 3) rad/s, sensor frame.
        rate_hz: sampling rate. side: "right" or "left".
        The recording starts and ends still with the palm down (upper arm vertical, elbow 90°);
        in between the forearm is supinated and pronated back any number of times.
        upper: (acc, gyr) of the upper-arm sensor during the same samples. Given, the pronation
        axis y comes from the relative angular velocity of both sensors (functional estimate,
        ``core.functional_calibration``), free of the upper arm's movement and of a carrying
        angle that changes with pronation; eq. 2's axis is kept, with the reason in
        ``.notes``, when that estimate is too uncertain or disagrees.
        flexion_axis: the upper arm's x axis in upper-sensor coordinates if known (start value
        of the fit; by default from the start pose).

    Returns:
        ``.rotation`` R_SF (3, 3); ``.quality``: repetitions, rotation_deg, axis_spread_deg,
        planarity, yz_angle_deg (angle between measured y and z⁻ before eq. 4),
        start_end_gravity_deg, still_start_s, still_end_s, still_gyro_dps (RMS residual rate in
        the still phases), gyro_bias_dps.

    Raises:
        CalibrationError (with .figure/.value/.limit) saying what to redo; InputError for arrays
        of the wrong shape or non-finite values.
    """
    s = _side_sign(side)
    what = "forearm calibration"
    redo = "the forearm with the palm down"
    tr = _split(acc, gyr, rate_hz, what, redo, limits, limits.forearm_rotation_deg)
    fit = fit_rotation(tr.gyr, tr.rate, tr.bias)
    _check_fit(fit, what, "turn the palm up and back down", limits.forearm_rotation_deg, limits)
    # the first movement from palm down is a supination: about -y (right) or +y (left)
    y = -s * fit.axis
    a0, a1 = _mean_dir(tr.acc, tr.phases[0]), _mean_dir(tr.acc, tr.phases[-1])
    z_minus = a0 + a1
    z_minus /= np.linalg.norm(z_minus)
    yz = angle_deg(y, z_minus)
    ge = angle_deg(a0, a1)
    quality = {
        **fit.as_dict(),
        "yz_angle_deg": round(yz, 2),
        "start_end_gravity_deg": round(ge, 2),
        "still_start_s": round(tr.still_start_s, 2),
        "still_end_s": round(tr.still_end_s, 2),
        "still_gyro_dps": round(tr.still_gyro_dps, 3),
        "gyro_bias_dps": round(float(np.degrees(np.linalg.norm(tr.bias))), 3),
    }
    if abs(90.0 - yz) > limits.yz_angle_tolerance_deg:
        raise CalibrationError(
            f"{what}: the rotation axis is {yz:.0f}° from the vertical-palm axis (should be 90°):"
            " the forearm was turned about the wrong axis or was not horizontal — keep the upper"
            " arm vertical and the forearm horizontal, turn only the palm, and redo",
            figure="yz_angle_deg",
            value=yz,
            limit=90.0 - limits.yz_angle_tolerance_deg,
        )
    if ge > limits.start_end_gravity_deg:
        raise CalibrationError(
            f"{what}: the palm did not face down both at the start and the end (they differ by "
            f"{ge:.0f}°, at most {limits.start_end_gravity_deg:.0f}°): end palm down as you "
            "started, and redo",
            figure="start_end_gravity_deg",
            value=ge,
            limit=limits.start_end_gravity_deg,
        )
    method, notes = "eqs. 2-5", ()
    if upper is not None:
        y, method, notes = _functional_forearm(tr, upper, y, flexion_axis, quality, limits)
    else:
        quality["functional"] = 0.0
        notes = (
            "functional pronation axis not tried: the upper-arm sensor's signals of this "
            "recording were not given",
        )
    return CalibrationResult(
        orthogonalise(y, z_minus), quality, "forearm", side, tr.bias, method, notes
    )


def _functional_forearm(tr: _Trial, upper, y: np.ndarray, flexion_axis, quality: dict, limits):
    """y from both sensors (``core.functional_calibration``) or eq. 2's y with the reason."""
    from core.functional_calibration import functional_forearm_axis, joint_trial

    try:
        u_acc, u_gyr = upper
    except (TypeError, ValueError):
        raise InputError("upper: expected (acc, gyr) of the upper-arm sensor") from None
    u_acc, u_gyr, _ = check_imu(u_acc, u_gyr, tr.rate, "forearm calibration, upper-arm sensor")
    if u_acc.shape[0] != tr.acc.shape[0]:
        raise InputError(
            f"forearm calibration: the upper-arm sensor has {u_acc.shape[0]} samples but the "
            f"forearm sensor {tr.acc.shape[0]}; pass the same samples of both"
        )
    trial = joint_trial(u_acc, u_gyr, tr.acc, tr.gyr, tr.rate, "pronation")
    fit, q, reason = functional_forearm_axis(trial, y, flexion_axis=flexion_axis)
    quality.update(q)
    if reason is not None:
        quality["functional"] = 0.0
        return y, "eqs. 2-5", (reason,)
    quality["functional"] = 1.0
    note = (
        f"pronation axis from both sensors' relative angular velocity ({fit.j2_std_deg:.2f}° 1σ,"
        f" {q['y_moved_deg']:.2f}° from eq. 2's); twist from the palm-down pose (eq. 3)"
    )
    return fit.j2, "functional y (both sensors) + eq. 3 z", (note,)


def calibrate_upper_arm(
    rotation: tuple[np.ndarray, np.ndarray],
    abduction: tuple[np.ndarray, np.ndarray],
    rate_hz: float,
    *,
    side: str = "right",
    limits: Limits = LIMITS,
    fore: tuple | None = None,
    fore_rotation: np.ndarray | None = None,
) -> CalibrationResult:
    """R_SF of the upper-arm sensor from two recordings, each (acc (N, 3) m/s², gyr (N, 3) rad/s)
    in sensor coordinates at ``rate_hz``.

    ``rotation``: endo/exorotation with the elbow on a table, still at start and end, any number
    of repetitions. ``abduction``: from the anatomical pose with the elbow flexed 90°, abduct the
    upper arm and lower it again, still at the start and end of every repetition.

    Returns ``.rotation`` R_SF and ``.quality``: repetitions, rotation_deg, axis_spread_deg,
    planarity (endo/exorotation); abduction_repetitions, abduction_deg, abduction_axis_spread_deg,
    abduction_gyro_deg (z⁻ vs the gyroscope's abduction axis), hanging_tilt_deg (y vs vertical
    while hanging), yz_angle_deg, still_start_s, still_end_s, abduction_still_start_s,
    abduction_still_end_s, still_gyro_dps, abduction_still_gyro_dps, gyro_bias_dps.
    Raises CalibrationError saying which movement to redo.

    ``fore``: ((acc, gyr) of the forearm sensor during the endo/exorotation, (acc, gyr) during
    the abduction), with ``fore_rotation`` (the forearm's R_SF): then the flexion axis x (its
    azimuth about y) is also estimated from the relative angular velocity of both sensors and
    replaces eq. 5's when the elbow flexed enough in those recordings to make it certain; else
    eq. 5's is kept and ``.notes`` says why (the protocol holds the elbow at 90°, so usually the
    flexion axis is left to ``core.refine_calibration`` on the task trials).
    """
    s = _side_sign(side)
    try:
        r_acc, r_gyr = rotation
        b_acc, b_gyr = abduction
    except (TypeError, ValueError):
        raise InputError(
            "calibrate_upper_arm: rotation and abduction must each be a pair (acc, gyr)"
        ) from None
    what_r, what_a = "upper-arm endo/exorotation", "upper-arm abduction"
    redo = "the arm with the elbow on the table"
    rt = _split(r_acc, r_gyr, rate_hz, what_r, redo, limits, limits.upper_rotation_deg)
    fit = fit_rotation(rt.gyr, rt.rate, rt.bias)
    _check_fit(fit, what_r, "rotate the upper arm in and out", limits.upper_rotation_deg, limits)
    ab = _split(b_acc, b_gyr, rate_hz, what_a, "the arm", limits, limits.abduction_deg)
    dirs = [_mean_dir(ab.acc, p) for p in ab.phases]
    # The abduction starts from the anatomical pose (the protocol): its first still phase is the
    # hanging arm, whose y axis points up. It is taken by position, never as the phase whose
    # gravity lies closest to the measured axis: after a shoulder flexion done instead of the
    # endo/exorotation the abducted phase would look like hanging and a frame ~170° wrong pass.
    hanging = dirs[0]
    y = fit.axis if hanging @ fit.axis >= 0 else -fit.axis
    tilt = angle_deg(y, hanging)
    # checked first: a rotation about the wrong axis also spoils the abduction checks below
    # (the abduction's axis can then lie near this "y"), which would blame the abduction
    if tilt > limits.hanging_tilt_deg:
        raise CalibrationError(
            f"{what_r}: its rotation axis is {tilt:.0f}° from the upper arm's long axis (seen "
            f"while the arm hung at the start of the abduction, at most "
            f"{limits.hanging_tilt_deg:.0f}°): the rotation was about the wrong axis (e.g. a "
            "shoulder flexion) — rotate the upper arm about its own long axis with the elbow on "
            "the table (forearm swinging in and out), start the abduction with the arm hanging, "
            "and redo both upper-arm movements",
            figure="hanging_tilt_deg",
            value=tilt,
            limit=limits.hanging_tilt_deg,
        )
    # rotation axis of the abduction from the gyroscope, as a check of the gravity-derived one
    w = ab.gyr - ab.bias
    moving = np.linalg.norm(w, axis=1) > MOVING_GYR
    if moving.sum() < 3:
        raise CalibrationError(
            f"{what_a}: the arm did not move (no rotation above "
            f"{np.degrees(MOVING_GYR):.0f} °/s): lift the arm sideways and lower it again, "
            "and redo",
            figure="abduction_deg",
            value=0.0,
            limit=limits.abduction_deg,
        )
    g_axis, g_planarity = principal_axis(w[moving])
    to_y = axis_angle_deg(g_axis, y)
    if to_y < limits.abduction_axis_to_y_deg:
        raise CalibrationError(
            f"{what_a}: the arm turned about its own long axis ({to_y:.0f}° from it, need "
            f"{limits.abduction_axis_to_y_deg:.0f}°) instead of being lifted sideways: keep the "
            "elbow bent 90° and lift the upper arm out to the side, and redo",
            figure="abduction_axis_to_y_deg",
            value=to_y,
            limit=limits.abduction_axis_to_y_deg,
        )
    zs, changes = [], []
    for k in range(len(dirs) - 1):
        d0, d1 = dirs[k], dirs[k + 1]
        change = angle_deg(d0, d1)
        if change < 10.0:
            continue
        low, high = (d0, d1) if d0 @ y >= d1 @ y else (d1, d0)  # low: closer to hanging
        c = s * np.cross(high, low)
        zs.append(c / np.linalg.norm(c))
        changes.append(change)
    if not zs or float(np.median(changes)) < limits.abduction_deg:
        med = float(np.median(changes)) if changes else 0.0
        raise CalibrationError(
            f"{what_a}: too little abduction ({med:.0f}° between the still phases, need "
            f"{limits.abduction_deg:.0f}°; hold still at the top and the bottom of every "
            "repetition): lift the arm further sideways, and redo",
            figure="abduction_deg",
            value=med,
            limit=limits.abduction_deg,
        )
    z_minus = np.mean(zs, axis=0)
    z_minus /= np.linalg.norm(z_minus)
    spread = float(np.sqrt(np.mean([angle_deg(z, z_minus) ** 2 for z in zs])))
    gyro_dev = axis_angle_deg(g_axis, z_minus)
    yz = angle_deg(y, z_minus)
    raises = sum(1 for k in range(len(dirs) - 1) if _is_raise(dirs[k], dirs[k + 1], y))
    quality = {
        **fit.as_dict(),
        "abduction_repetitions": raises,
        "abduction_deg": round(float(np.median(changes)), 2),
        "abduction_axis_spread_deg": round(spread, 3),
        "abduction_gyro_deg": round(gyro_dev, 2),
        "abduction_planarity": round(g_planarity, 4),
        "hanging_tilt_deg": round(tilt, 2),
        "yz_angle_deg": round(yz, 2),
        "still_start_s": round(rt.still_start_s, 2),
        "still_end_s": round(rt.still_end_s, 2),
        "abduction_still_start_s": round(ab.still_start_s, 2),
        "abduction_still_end_s": round(ab.still_end_s, 2),
        "still_gyro_dps": round(rt.still_gyro_dps, 3),
        "abduction_still_gyro_dps": round(ab.still_gyro_dps, 3),
        "gyro_bias_dps": round(float(np.degrees(np.linalg.norm(rt.bias))), 3),
    }
    if spread > limits.axis_spread_deg:
        raise CalibrationError(
            f"{what_a}: the repetitions disagree (axis spread {spread:.1f}°, at most "
            f"{limits.axis_spread_deg:.0f}°): lift the arm in the same sideways plane every "
            "time, and redo",
            figure="abduction_axis_spread_deg",
            value=spread,
            limit=limits.axis_spread_deg,
        )
    if gyro_dev > limits.abduction_gyro_deg:
        raise CalibrationError(
            f"{what_a}: the arm did not move in one plane (gyroscope axis {gyro_dev:.0f}° from "
            f"the axis between the still poses, at most {limits.abduction_gyro_deg:.0f}°): lift "
            "the arm straight out to the side and back with the elbow fixed, and redo",
            figure="abduction_gyro_deg",
            value=gyro_dev,
            limit=limits.abduction_gyro_deg,
        )
    if abs(90.0 - yz) > limits.upper_yz_angle_tolerance_deg:
        raise CalibrationError(
            f"upper-arm calibration: the endo/exorotation axis and the abduction axis are "
            f"{yz:.0f}° apart (should be 90°): redo both upper-arm movements as instructed",
            figure="yz_angle_deg",
            value=yz,
            limit=90.0 - limits.upper_yz_angle_tolerance_deg,
        )
    rot = orthogonalise(y, z_minus)
    method, notes = "eqs. 2-5", ()
    quality["functional"] = 0.0
    if fore is None or fore_rotation is None:
        notes = (
            "functional flexion axis not tried: the forearm sensor's signals of these "
            "recordings and its R_SF were not given (eq. 5's axis is used)",
        )
    else:
        rot, method, notes = _functional_upper(rt, ab, fore, fore_rotation, rot, quality)
    return CalibrationResult(rot, quality, "upper_arm", side, rt.bias, method, notes)


def _functional_upper(rt: _Trial, ab: _Trial, fore, fore_rotation, rot, quality: dict):
    """x from both sensors in the endo/exorotation and abduction recordings, if they flexed the
    elbow enough (``core.functional_calibration.functional_flexion_axis``)."""
    from core.functional_calibration import functional_flexion_axis, joint_trial

    try:
        (fr_acc, fr_gyr), (fa_acc, fa_gyr) = fore
    except (TypeError, ValueError):
        raise InputError(
            "fore: expected ((acc, gyr) during the endo/exorotation, (acc, gyr) during the "
            "abduction) of the forearm sensor"
        ) from None
    trials = []
    for name, t, (acc, gyr) in (
        ("endo/exorotation", rt, (fr_acc, fr_gyr)),
        ("abduction", ab, (fa_acc, fa_gyr)),
    ):
        a, g, _ = check_imu(acc, gyr, t.rate, f"upper-arm {name}, forearm sensor")
        if a.shape[0] != t.acc.shape[0]:
            raise InputError(
                f"upper-arm {name}: the forearm sensor has {a.shape[0]} samples but the "
                f"upper-arm sensor {t.acc.shape[0]}; pass the same samples of both"
            )
        trials.append(joint_trial(t.acc, t.gyr, a, g, t.rate, name))
    est = functional_flexion_axis(trials, rot, np.asarray(fore_rotation, dtype=np.float64))
    quality["x_functional_std_deg"] = round(est.std_deg, 3)
    quality["x_moved_deg"] = round(est.moved_deg, 3)
    if est.fit is not None:
        quality["functional_flexion_path_deg"] = round(est.fit.flexion_path_deg, 1)
        quality["functional_condition"] = round(est.fit.condition, 1)
    if not est.accepted:
        return rot, "eqs. 2-5", (est.reason,)
    quality["functional"] = 1.0
    x = est.x_axis
    y = rot[:, 1]
    return np.column_stack([x, y, np.cross(x, y)]), "eq. 2 y + functional x", (est.reason,)


def _is_raise(d0: np.ndarray, d1: np.ndarray, y: np.ndarray) -> bool:
    """A movement between two still poses that lifts the arm by at least 10°."""
    return angle_deg(d0, d1) >= 10.0 and d1 @ y < d0 @ y
