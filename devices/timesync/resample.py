"""Resampling of IMU samples onto one uniform time grid, preserving the gyroscope's rotation.

Angular rates are not interpolated directly: the gyroscope is integrated to an orientation at
its native sample times, the orientation is interpolated on the grid by slerp, and the rate on
the grid is the rate that carries the orientation from one grid point to the next. So the
rotation integrated from the grid rates equals the rotation integrated from the native rates
(exactly at every grid point).

Convention (the same for native and grid samples): sample k's angular rate ω_k (rad/s, sensor
frame) is constant over [t_k, t_{k+1}): q_{k+1} = q_k ⊗ exp(ω_k·(t_{k+1} − t_k)), quaternions
[w, x, y, z], body-frame increments multiplied on the right. Accelerometer (m/s²) and
magnetometer samples are interpolated linearly.

Gaps: a native interval longer than ``max_gap_samples`` + 1.5 nominal periods (more than
``max_gap_samples`` missing samples) is not bridged: grid points inside it, or outside the
device's first/last sample, are marked invalid (``valid`` False, values NaN), and the grid rate
is valid only between two valid grid points with no gap between them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "Resampled",
    "grid_usable",
    "integrate_gyro",
    "resample_devices",
    "resample_imu",
    "uniform_grid",
]


@dataclass
class Resampled:
    """One device on the grid ``t`` (s): ``gyr`` rad/s, ``acc`` m/s², ``mag`` (any unit),
    ``quat`` [w,x,y,z] the integrated gyroscope orientation (relative to the device's first
    sample; meaningful only within a run without gaps); ``valid``: usable samples."""

    t: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray | None
    mag: np.ndarray | None
    quat: np.ndarray
    valid: np.ndarray


def uniform_grid(t_start: float, t_end: float, rate_hz: float) -> np.ndarray:
    """Times k / rate_hz (s) for every integer k with t_start ≤ k / rate_hz ≤ t_end."""
    if rate_hz <= 0:
        raise ValueError(f"uniform_grid: rate must be positive, got {rate_hz}")
    k0 = int(np.ceil(t_start * rate_hz - 1e-9))
    k1 = int(np.floor(t_end * rate_hz + 1e-9))
    return np.arange(k0, k1 + 1, dtype=np.float64) / rate_hz


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions [x, y, z, w] (scipy's order), broadcasting."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        axis=-1,
    )


def _scan_product(dq: np.ndarray) -> np.ndarray:
    """Inclusive prefix product dq_0 ⊗ dq_1 ⊗ … ⊗ dq_k of quaternions [x,y,z,w].

    Blocked so the Python loops run about 2·√N times over arrays of about √N quaternions.
    """
    n = dq.shape[0]
    b = max(1, int(np.sqrt(n)))
    nb = -(-n // b)
    p = np.zeros((nb * b, 4))
    p[:, 3] = 1.0
    p[:n] = dq
    p = np.ascontiguousarray(p.reshape(nb, b, 4).transpose(1, 0, 2))  # p[j]: j-th of each block
    for j in range(1, b):  # scan inside every block at once
        p[j] = _qmul(p[j - 1], p[j])
    off = np.zeros((nb, 4))
    off[0, 3] = 1.0
    for i in range(1, nb):  # carry from block to block
        off[i] = _qmul(off[i - 1], p[-1, i - 1])
    q = _qmul(off[None, :, :], p).transpose(1, 0, 2).reshape(nb * b, 4)[:n]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def integrate_gyro(t: np.ndarray, gyr: np.ndarray, gap: np.ndarray | None = None) -> np.ndarray:
    """Orientation [w,x,y,z] at each sample time from rates ``gyr`` (N×3, rad/s) at times ``t``
    (s, increasing), starting at identity; intervals flagged in ``gap`` (N−1) add no rotation."""
    t = np.asarray(t, dtype=np.float64)
    w = np.asarray(gyr, dtype=np.float64)
    n = t.size
    rv = w[:-1] * np.diff(t)[:, None]
    if gap is not None:
        rv[np.asarray(gap, dtype=bool)] = 0.0
    dq = Rotation.from_rotvec(rv).as_quat() if n > 1 else np.zeros((0, 4))
    q = np.empty((n, 4))
    q[0] = (0.0, 0.0, 0.0, 1.0)
    if n > 1:
        q[1:] = _scan_product(dq)
    return Rotation.from_quat(q).as_quat(scalar_first=True)


def _grid_index(
    t: np.ndarray, g: np.ndarray, gap: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For grid times ``g`` on native times ``t`` with ``gap`` flags (N − 1): the native
    interval of each grid point, whether it is the last native sample, whether it is valid,
    and whether it has a rate (valid, and so are the next grid point and the native run between
    them; the last grid point takes the rate of the step before it)."""
    k = np.searchsorted(t, g, side="right") - 1
    inside = (k >= 0) & (k < t.size - 1)
    at_end = g == t[-1]
    kk = np.clip(k, 0, t.size - 2)
    valid = (inside & ~gap[kk]) | at_end
    # runs: native intervals between gaps; grid rate only within one run
    run = np.concatenate(([0], np.cumsum(gap)))[kk]
    has_rate = np.zeros(g.size, bool)
    if g.size > 1:
        ok = valid[:-1] & valid[1:] & (run[:-1] == run[1:])
        has_rate[:-1] = ok
        has_rate[-1] = bool(valid[-1] and ok[-1])
    return kk, at_end, valid, has_rate


def grid_usable(
    t: np.ndarray,
    grid: np.ndarray,
    *,
    max_gap_samples: int = 3,
    period_s: float | None = None,
) -> np.ndarray:
    """The grid points where :func:`resample_imu` of the same native times ``t`` (finite
    samples) gives finite values of every signal (valid and with a rate), from the times
    alone: what a trial's gap-free stretches are made of, without resampling it."""
    t = np.asarray(t, dtype=np.float64)
    g = np.asarray(grid, dtype=np.float64)
    if t.size < 2:
        return np.zeros(g.size, bool)
    dt = np.diff(t)
    period = float(period_s) if period_s else float(np.median(dt))
    _, _, valid, has_rate = _grid_index(t, g, dt > (max_gap_samples + 1.5) * period)
    return valid & has_rate


def resample_imu(
    t: np.ndarray,
    gyr: np.ndarray,
    grid: np.ndarray,
    *,
    acc: np.ndarray | None = None,
    mag: np.ndarray | None = None,
    max_gap_samples: int = 3,
    period_s: float | None = None,
) -> Resampled:
    """Resample one device onto ``grid`` (s, uniform). ``t``: the device's sample host times
    (s, strictly increasing, e.g. ``DeviceSync.host_time_s[DeviceSync.order]``); ``gyr`` N×3
    rad/s; ``acc``/``mag`` N×3 or None; ``period_s`` nominal sample period (median step if None).
    """
    t = np.asarray(t, dtype=np.float64)
    gyr = np.asarray(gyr, dtype=np.float64)
    g = np.asarray(grid, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or gyr.shape != (t.size, 3):
        raise ValueError("resample_imu: need ≥ 2 samples, t (N,) and gyr (N, 3)")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise ValueError("resample_imu: sample times must be strictly increasing")
    period = float(period_s) if period_s else float(np.median(dt))
    gap = dt > (max_gap_samples + 1.5) * period
    q = integrate_gyro(t, gyr, gap)

    kk, at_end, valid, has_rate = _grid_index(t, g, gap)
    tau = np.where(at_end, 1.0, (g - t[kk]) / dt[kk])
    rv = gyr[kk] * (dt[kk] * tau)[:, None]
    qg = Rotation.from_quat(q[kk], scalar_first=True) * Rotation.from_rotvec(rv)
    quat = qg.as_quat(scalar_first=True)
    m = g.size
    w = np.full((m, 3), np.nan)
    if m > 1:
        step = np.diff(g)
        rel = qg[:-1].inv() * qg[1:]
        rate = rel.as_rotvec() / step[:, None]
        w[has_rate] = np.concatenate([rate, rate[-1:]])[has_rate]
    quat[~valid] = np.nan

    def lin(x: np.ndarray | None) -> np.ndarray | None:
        if x is None:
            return None
        x = np.asarray(x, dtype=np.float64)
        out = np.stack([np.interp(g, t, x[:, i]) for i in range(x.shape[1])], axis=1)
        out[~valid] = np.nan
        return out

    return Resampled(t=g, gyr=w, acc=lin(acc), mag=lin(mag), quat=quat, valid=valid)


def resample_devices(
    series: Mapping[str, Mapping[str, np.ndarray]],
    rate_hz: float,
    *,
    span: str = "union",
    max_gap_samples: int = 3,
) -> tuple[np.ndarray, dict[str, Resampled]]:
    """Resample several devices onto one grid at ``rate_hz``.

    ``series``: per device a mapping with ``t`` (host times, s), ``gyr`` and optionally ``acc``,
    ``mag`` (see :func:`resample_imu`). ``span``: "union" (from the first device's start to the
    last one's end; a device missing there is marked invalid) or "overlap" (only where every
    device has data). Returns the grid and each device's :class:`Resampled`.
    """
    if not series:
        raise ValueError("resample_devices: no devices")
    starts = [float(np.min(s["t"])) for s in series.values()]
    ends = [float(np.max(s["t"])) for s in series.values()]
    if span == "union":
        a, b = min(starts), max(ends)
    elif span == "overlap":
        a, b = max(starts), min(ends)
        if b < a:
            raise ValueError("resample_devices: the devices' recordings do not overlap")
    else:
        raise ValueError(f"resample_devices: span must be 'union' or 'overlap', got {span!r}")
    grid = uniform_grid(a, b, rate_hz)
    out = {
        name: resample_imu(
            s["t"],
            s["gyr"],
            grid,
            acc=s.get("acc"),
            mag=s.get("mag"),
            max_gap_samples=max_gap_samples,
        )
        for name, s in series.items()
    }
    return grid, out
