"""A synthetic ProcessedSession with known values, for tests, benchmarks and trying the review.

No pipeline is involved: the arm moves along smooth known curves, the "free" estimate is the
"constrained" one with a growing heading error, and the raw signals are what ideal sensors with
the given R_SF would measure (gravity and angular rate only, plus a little noise).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from app.processing.model import (
    SEGMENTS,
    CalibrationResult,
    DeviceSignals,
    ElbowAngles,
    Estimate,
    ProcessedSession,
    SessionInfo,
    Step,
    TrialResult,
)

__all__ = ["synthetic_session"]

GRAVITY = 9.81


def _arm(t: np.ndarray) -> tuple[Rotation, Rotation, np.ndarray, np.ndarray, np.ndarray]:
    """Upper-arm and forearm segment->global rotations and the generating elbow angles (deg)."""
    elev = 40.0 + 30.0 * np.sin(2 * np.pi * 0.11 * t)  # upper arm forward elevation
    yaw = 20.0 * np.sin(2 * np.pi * 0.05 * t)
    flex = 60.0 + 45.0 * np.sin(2 * np.pi * 0.23 * t + 0.5)
    pron = 30.0 * np.sin(2 * np.pi * 0.17 * t)
    carry = 8.0 + 2.0 * np.sin(2 * np.pi * 0.07 * t)
    # Hanging arm: segment y (proximal) = global z (up), x = global x, z = global -y; forward
    # elevation and flexion then turn the distal end towards +y about the lateral x axis.
    r_u = Rotation.from_euler("ZX", np.column_stack([yaw, 90.0 + elev]), degrees=True)
    # Elbow: flexion about the upper arm's x axis (lateral), carrying about z, pronation about y.
    r_elbow = Rotation.from_euler("XZY", np.column_stack([flex, carry, pron]), degrees=True)
    return r_u, r_u * r_elbow, flex, carry, pron


def _adduction_deg(r_u: Rotation, r_f: Rotation) -> np.ndarray:
    x_u = r_u.apply([1.0, 0.0, 0.0])
    y_f = r_f.apply([0.0, 1.0, 0.0])
    return np.degrees(np.arcsin(np.clip(np.sum(x_u * y_f, axis=1), -1.0, 1.0)))


def _signals(
    device_id: str,
    segment: str,
    t0: float,
    t1: float,
    rate_hz: float,
    r_sf: np.ndarray,
    which: int,
    rng: np.random.Generator,
    with_mag: bool,
) -> DeviceSignals:
    # The device samples on its own clock: a small offset from the processing grid.
    ts = np.arange(t0 + 0.0003 * (which + 1), t1, 1.0 / rate_hz)
    r_gf = _arm(ts)[0 if which == 0 else 1]
    r_gs = r_gf * Rotation.from_matrix(r_sf).inv()  # R_GS = R_GF R_FS, R_FS = R_SF^T
    acc = r_gs.inv().apply([0.0, 0.0, GRAVITY]) + rng.normal(0.0, 0.02, (len(ts), 3))
    d = (r_gs[:-1].inv() * r_gs[1:]).as_rotvec() * rate_hz
    gyr = np.vstack([d, d[-1:]]) + rng.normal(0.0, 0.005, (len(ts), 3))
    mag = r_gs.inv().apply([0.0, 0.4, -0.9]) if with_mag else None
    return DeviceSignals(device_id, segment, ts, acc, gyr, mag)


def synthetic_session(
    task_durations_s: tuple[float, ...] = (20.0,),
    *,
    rate_hz: float = 100.0,
    calibration_s: float = 6.0,
    heading_drift_deg_per_s: float = 0.5,
    side: str = "right",
    seed: int = 0,
) -> ProcessedSession:
    """A session with one calibration trial (no estimates, 3 steps) and the given task trials.

    Both estimates and the angles are exact functions of time; "free" has a heading error of
    ``heading_drift_deg_per_s`` × t on the forearm. Devices: "dev-upper" (with magnetometer) on
    the upper arm, "dev-fore" (without) on the forearm.
    """
    rng = np.random.default_rng(seed)
    r_sf = {
        "upper_arm": Rotation.from_euler("xyz", [10, -20, 95], degrees=True).as_matrix(),
        "forearm": Rotation.from_euler("xyz", [-5, 170, 15], degrees=True).as_matrix(),
    }
    dev = {"upper_arm": "dev-upper", "forearm": "dev-fore"}
    trials: list[TrialResult] = []
    start = 1.0

    def signals(t0: float, t1: float) -> list[DeviceSignals]:
        return [
            _signals(dev[s], s, t0, t1, rate_hz, r_sf[s], i, rng, with_mag=(s == "upper_arm"))
            for i, s in enumerate(SEGMENTS)
        ]

    if calibration_s > 0:
        end = start + calibration_s
        third = calibration_s / 3
        steps = [
            Step(f"pronation {k + 1}", start + k * third, start + (k + 0.8) * third)
            for k in range(3)
        ]
        trials.append(
            TrialResult(
                "calibration",
                "calibration",
                start,
                end,
                np.zeros(0),
                None,
                None,
                signals(start, end),
                steps,
            )
        )
        start = end + 2.0
    for k, dur in enumerate(task_durations_s):
        end = start + dur
        t = start + np.arange(round(dur * rate_hz)) / rate_hz
        r_u, r_f, flex, carry, pron = _arm(t)
        drift = Rotation.from_euler(
            "z", heading_drift_deg_per_s * (t - start)[:, None], degrees=True
        )
        r_f_free = drift * r_f
        est = {}
        for var, rf in (("constrained", r_f), ("free", r_f_free)):
            off = 0.0 if var == "constrained" else 3.0
            est[var] = Estimate(
                quats={
                    "upper_arm": r_u.as_quat(scalar_first=True),
                    "forearm": rf.as_quat(scalar_first=True),
                },
                angles=ElbowAngles(
                    adduction=_adduction_deg(r_u, rf),
                    flexion=flex + off,
                    carrying=carry + off,
                    pronation=pron + off,
                ),
            )
        trials.append(
            TrialResult(
                f"task {k + 1}",
                "task",
                start,
                end,
                t,
                est["constrained"],
                est["free"],
                signals(start, end),
                figures={"heading_drift_deg_per_min": 60.0 * heading_drift_deg_per_s},
            )
        )
        start = end + 1.0
    cals = {
        s: CalibrationResult(
            s, dev[s], r_sf[s], {"rotation_deg": 1.5 + i, "axis_spread_deg": 2.0}, "calibration"
        )
        for i, s in enumerate(SEGMENTS)
    }
    sync = {
        dev[s]: {
            "drift_ppm": -40.0 + 75.0 * i,
            "offset_s": 0.012 * (i + 1),
            "jitter_ms": 0.4,
            "alignment_uncertainty_ms": 0.3,
            "gaps": 0,
        }
        for i, s in enumerate(SEGMENTS)
    }
    info = SessionInfo(
        name="synthetic",
        subject="S00",
        side=side,
        start_time="2026-12-13T09:00:00Z",
        devices=[{"id": dev[s], "segment": s} for s in SEGMENTS],
    )
    params = {"method": "luinge2007", "sqrt_R_deg": 5.0, "rate_hz": rate_hz}
    return ProcessedSession(info, cals, sync, params, trials, software_version="0.1.0-synthetic")
