"""Elbow kinematics from two segment orientations.

Conventions
-----------
- Quaternions are ``[w, x, y, z]``, segment -> global (they rotate segment coordinates into global
  coordinates), global z up. Arrays of shape (N, 4) or (4,).
- Segment frames follow the paper (van der Helm & Pronk 1995): y along the segment pointing
  proximal, z dorsal, x = y × z. For a **right** arm x then points laterally, and the frames map to
  ISB (Wu et al. 2005) as x = Z_ISB, y = Y_ISB, z = −X_ISB.
- A **left** arm uses the same right-handed rule x = y × z (y proximal, z dorsal), so its x axis
  points *medially*. This is the right arm's frame seen in a mirror (reflection through the
  sagittal plane) with the mirrored x axis negated to keep the frame right-handed. Every quantity
  below is reported for a left arm after mirroring it onto the right arm, so the anatomical
  meaning (and sign) of each angle is the same on both sides.

Angles
------
- Adduction γ = asin(x_U · y_F) (paper eq. 6 without the small-angle approximation), in degrees,
  mirrored for a left arm. γ > 0 when the forearm is adducted (varus: the wrist end deviates
  medially); the normal valgus carrying angle c gives γ ≈ −c.
- Elbow angles (ISB): the relative rotation of the forearm in the humerus frame, both in ISB axes,
  decomposed as R = Rz(flexion) · Rx(carrying') · Ry(pronation) (intrinsic Z-X'-Y''): flexion about
  the humerus Z axis (positive = flexion), rotation about the floating axis, pronation about the
  forearm Y axis (positive = pronation). We report the carrying angle as −carrying' so that the
  physiological valgus carrying angle is positive; then sin(γ) = x_U·y_F = −sin(carrying) exactly.
- Error metric (paper section 3): the smallest rotation angle between the estimated and the
  reference orientation of the forearm relative to the upper arm.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from core.errors import InputError

__all__ = [
    "PAPER_TO_ISB",
    "adduction_deg",
    "elbow_angles_deg",
    "mirror_left_to_right",
    "relative_orientation_error_deg",
    "relative_quat",
]

# Columns: the ISB axes X, Y, Z of a right-arm segment expressed in the paper's segment frame.
# X_ISB = -z_paper, Y_ISB = y_paper, Z_ISB = x_paper.
PAPER_TO_ISB = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])

# Reflection through the sagittal plane in segment coordinates (x is the lateral/medial axis).
_MIRROR = np.diag([-1.0, 1.0, 1.0])


def _as_quat_array(q: np.ndarray, name: str) -> tuple[np.ndarray, bool]:
    """Return (N, 4) float64 unit quaternions and whether the input was a single (4,) quaternion."""
    arr = np.asarray(q, dtype=np.float64)
    single = arr.ndim == 1
    if single:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise InputError(
            f"{name}: expected quaternions of shape (N, 4) or (4,) as [w, x, y, z], "
            f"got shape {np.shape(q)}; pass one quaternion per sample"
        )
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: contains NaN or infinite values; remove or fill those samples")
    norm = np.linalg.norm(arr, axis=1)
    if np.any(norm < 1e-9):
        raise InputError(f"{name}: contains zero-length quaternions; every sample needs a rotation")
    return arr / norm[:, None], single


def check_side(side: str) -> None:
    """Raise ``InputError`` unless ``side`` is "right" or "left" (the one check of core)."""
    if side not in ("right", "left"):
        raise InputError(f"side: expected 'right' or 'left', got {side!r}")


def _relative_matrix(q_upper, q_fore, side: str) -> tuple[np.ndarray, bool]:
    """Forearm frame in upper-arm coordinates (N, 3, 3), mirrored onto a right arm if left."""
    check_side(side)
    qu, single_u = _as_quat_array(q_upper, "q_upper")
    qf, single_f = _as_quat_array(q_fore, "q_fore")
    if qu.shape[0] != qf.shape[0]:
        raise InputError(
            f"q_upper has {qu.shape[0]} samples but q_fore has {qf.shape[0]}; "
            "both segments need the same samples"
        )
    ru = Rotation.from_quat(qu, scalar_first=True).as_matrix()
    rf = Rotation.from_quat(qf, scalar_first=True).as_matrix()
    rel = np.einsum("nji,njk->nik", ru, rf)
    if side == "left":
        rel = _MIRROR @ rel @ _MIRROR
    return rel, single_u and single_f


def _out(x: np.ndarray, single: bool) -> np.ndarray:
    return x[0] if single else x


def relative_quat(q_upper: np.ndarray, q_fore: np.ndarray) -> np.ndarray:
    """Orientation of the forearm relative to the upper arm: q_upper⁻¹ ⊗ q_fore.

    Args:
        q_upper: (N, 4) or (4,) upper arm -> global, [w, x, y, z].
        q_fore: (N, 4) or (4,) forearm -> global, [w, x, y, z].

    Returns:
        (N, 4) or (4,) forearm -> upper arm, [w, x, y, z], with w >= 0.
    """
    qu, single_u = _as_quat_array(q_upper, "q_upper")
    qf, single_f = _as_quat_array(q_fore, "q_fore")
    if qu.shape[0] != qf.shape[0]:
        raise InputError(
            f"q_upper has {qu.shape[0]} samples but q_fore has {qf.shape[0]}; "
            "both segments need the same samples"
        )
    ru = Rotation.from_quat(qu, scalar_first=True)
    rf = Rotation.from_quat(qf, scalar_first=True)
    q = (ru.inv() * rf).as_quat(canonical=True, scalar_first=True)
    return _out(q, single_u and single_f)


def mirror_left_to_right(rel: np.ndarray) -> np.ndarray:
    """Mirror (N, 3, 3) left-arm relative rotations onto the equivalent right-arm ones."""
    return _MIRROR @ np.asarray(rel, dtype=np.float64) @ _MIRROR


def adduction_deg(q_upper: np.ndarray, q_fore: np.ndarray, *, side: str = "right") -> np.ndarray:
    """Adduction angle γ = asin(x_U · y_F) in degrees, (N,) or a scalar array.

    Positive = varus (forearm adducted); a valgus carrying angle c gives γ ≈ −c. For a left arm
    the angle is mirrored so that the sign has the same anatomical meaning.
    """
    rel, single = _relative_matrix(q_upper, q_fore, side)
    # x_U · y_F = e_x^T (R_U^T R_F) e_y = rel[0, 1]
    gamma = np.degrees(np.arcsin(np.clip(rel[:, 0, 1], -1.0, 1.0)))
    return _out(gamma, single)


def elbow_angles_deg(q_upper: np.ndarray, q_fore: np.ndarray, side: str = "right") -> np.ndarray:
    """ISB elbow angles in degrees: (N, 3) columns flexion, carrying angle, pronation.

    Flexion about the humerus Z_ISB (= x_paper) axis, positive = flexion; carrying angle about the
    floating axis, positive = valgus; pronation about the forearm Y_ISB (= y_paper) axis, positive
    = pronation. All three are zero when the two segment frames coincide. Left arms are mirrored
    onto the right arm first. Angles are in (-180, 180], carrying in [-90, 90].
    """
    rel, single = _relative_matrix(q_upper, q_fore, side)
    r = PAPER_TO_ISB.T @ rel @ PAPER_TO_ISB
    # R = Rz(a) Rx(b) Ry(c): R[2,1] = sin b, R[0,1] = -sin a cos b, R[1,1] = cos a cos b,
    # R[2,0] = -cos b sin c, R[2,2] = cos b cos c (no gimbal lock for elbows: |b| < 90°)
    flex = np.arctan2(-r[:, 0, 1], r[:, 1, 1])
    carry = np.arcsin(np.clip(r[:, 2, 1], -1.0, 1.0))
    pron = np.arctan2(-r[:, 2, 0], r[:, 2, 2])
    return _out(np.degrees(np.stack([flex, -carry, pron], axis=1)), single)


def relative_orientation_error_deg(
    q_upper_est: np.ndarray,
    q_fore_est: np.ndarray,
    q_upper_ref: np.ndarray,
    q_fore_ref: np.ndarray,
) -> np.ndarray:
    """Paper's error metric: smallest rotation angle (deg) between the estimated and the reference
    forearm-relative-to-upper-arm orientations, (N,) or a scalar array.

    It does not depend on the global heading of either estimate, only on the relative orientation.
    """
    q_est = np.atleast_2d(relative_quat(q_upper_est, q_fore_est))
    q_ref = np.atleast_2d(relative_quat(q_upper_ref, q_fore_ref))
    if q_est.shape != q_ref.shape:
        raise InputError(
            f"estimate has {q_est.shape[0]} samples but reference has {q_ref.shape[0]}; "
            "compare the same samples"
        )
    diff = Rotation.from_quat(q_est, scalar_first=True).inv() * Rotation.from_quat(
        q_ref, scalar_first=True
    )
    err = np.degrees(diff.magnitude())
    single = np.asarray(q_upper_est).ndim == 1 and np.asarray(q_upper_ref).ndim == 1
    return _out(err, single)
