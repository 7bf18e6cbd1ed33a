"""Live arm orientations for ``armtrack record --view``: core's online filter on arriving blocks.

:class:`LiveArm` takes blocks of both IMUs' samples on the live (causal) session timeline, puts
them on one uniform grid ``k / rate_hz`` (session seconds) by linear interpolation of acc and gyr
(good enough for a live picture; ``armtrack process`` resamples rotation-preservingly), and runs
two ``core.constraint.ArmFilter``: with the elbow constraint (``method``, √R =
``adduction_std_deg``) and without it. As in processing, the free estimate is turned about the
vertical by one constant angle per segment, matched to the constrained one over the first
``HEADING_MATCH_S`` after the constraint took hold, so their difference is the drift the
constraint removes. Grid points where a device has a gap of more than ``max_gap_samples`` (or no
data: dropped view blocks, a disconnect) are NaN, and the filters start again after such a gap.

Conventions: signals in sensor coordinates (m/s², rad/s), R_SF 3×3 with columns = segment x, y,
z in sensor coordinates; quaternions [w, x, y, z] segment -> global; angles in degrees.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from app.processing.results import ElbowAngles, Estimate, heading_correction_deg
from app.segments import SEGMENTS
from core import kinematics
from core.constraint import ArmFilter

__all__ = ["HEADING_MATCH_S", "LiveArm"]

HEADING_MATCH_S = 2.0
BUFFER_S = 10.0  # a device ahead of the other keeps at most this much unconsumed signal


class LiveArm:
    """Online estimates of both segments from blocks of samples (see the module docstring).

    ``rotations``: ``{"upper": R_SF, "forearm": R_SF}``; ``side``: "right" | "left".
    """

    def __init__(
        self,
        rate_hz: float,
        rotations: dict[str, np.ndarray],
        *,
        side: str = "right",
        method: str = "paper",
        adduction_std_deg: float = 10.0,
        max_gap_samples: int = 3,
    ) -> None:
        self.rate_hz = float(rate_hz)
        self.rot = {s: np.asarray(rotations[s], dtype=float) for s in SEGMENTS}
        self.side = side
        self.method = method
        self.adduction_std_deg = float(adduction_std_deg)
        self.max_gap_s = (max_gap_samples + 1) / self.rate_hz
        self._t = {s: np.zeros(0) for s in SEGMENTS}
        self._acc = {s: np.zeros((0, 3)) for s in SEGMENTS}
        self._gyr = {s: np.zeros((0, 3)) for s in SEGMENTS}
        self._next_k: int | None = None
        self._reset()
        self.starts = 0  #: how often the filters started (1 + restarts after gaps)

    # ------------------------------------------------------------------ state
    def _reset(self) -> None:
        self._con: ArmFilter | None = None
        self._free: ArmFilter | None = None
        self._run_samples = 0
        self._match = np.zeros((2, 2))  # per segment: sum sin, sum cos of the heading difference
        self._matched = 0
        self._psi = np.zeros(2)  # rad, free -> constrained heading per segment

    @property
    def aligned(self) -> bool:
        """Whether the constraint has taken hold in the current run of the filters."""
        return self._con is not None and self._con.align_at is not None

    def status(self) -> str:
        """One line on the estimator's state."""
        if self._con is None:
            return "orientation filter: waiting for both IMUs"
        if not self.aligned:
            return "orientation filter: running; the elbow constraint waits for arm movement"
        return (
            f"orientation filter: constraint on ({self.method}, √R {self.adduction_std_deg:g}°), "
            f"relative heading found {math.degrees(self._con.relative_heading or 0.0):+.0f}°"
        )

    # ------------------------------------------------------------------ input
    def add(self, segment: str, time_s: np.ndarray, acc: np.ndarray, gyr: np.ndarray) -> None:
        """Samples of one IMU (session seconds, sensor coordinates), in any order."""
        t = np.asarray(time_s, dtype=float)
        if not t.size or segment not in self._t:
            return
        t_all = np.concatenate([self._t[segment], t])
        a_all = np.concatenate([self._acc[segment], np.asarray(acc, dtype=float)])
        g_all = np.concatenate([self._gyr[segment], np.asarray(gyr, dtype=float)])
        if t_all.size > 1 and np.any(np.diff(t_all) <= 0):
            t_all, first = np.unique(t_all, return_index=True)  # sorted, duplicates dropped
            a_all, g_all = a_all[first], g_all[first]
        keep = t_all >= t_all[-1] - BUFFER_S
        self._t[segment], self._acc[segment], self._gyr[segment] = (
            t_all[keep],
            a_all[keep],
            g_all[keep],
        )

    # ------------------------------------------------------------------ output
    def step(self) -> tuple[np.ndarray, Estimate, Estimate] | None:
        """Estimates on the grid points that both IMUs now cover (None when there are none)."""
        if any(self._t[s].size < 2 for s in SEGMENTS):
            return None
        last = min(self._t[s][-1] for s in SEGMENTS)
        if self._next_k is None:
            self._next_k = math.ceil(max(self._t[s][0] for s in SEGMENTS) * self.rate_hz)
        k_end = math.floor(last * self.rate_hz)
        if k_end < self._next_k:
            return None
        grid = np.arange(self._next_k, k_end + 1) / self.rate_hz
        self._next_k = k_end + 1
        acc, gyr, ok = {}, {}, np.ones(grid.size, dtype=bool)
        for s in SEGMENTS:
            acc[s], gyr[s], valid = self._interp(s, grid)
            ok &= valid
        n = grid.size
        q = {v: np.full((2, n, 4), np.nan) for v in ("constrained", "free")}
        if not ok[0]:
            self._reset()
        for a, b in _runs(ok):
            seg_acc = np.stack([acc[s][a:b] @ self.rot[s] for s in SEGMENTS])
            seg_gyr = np.stack([gyr[s][a:b] @ self.rot[s] for s in SEGMENTS])
            if self._con is None:
                self._con = ArmFilter(
                    self.rate_hz, method=self.method, adduction_std_deg=self.adduction_std_deg,
                    side=self.side,
                )  # fmt: skip
                self._free = ArmFilter(self.rate_hz, method=None, adduction_std_deg=None)
                self.starts += 1
            con = self._con.update_batch(seg_acc, seg_gyr).q
            free = self._free.update_batch(seg_acc, seg_gyr).q
            start = self._run_samples
            self._run_samples += b - a
            q["constrained"][:, a:b] = con
            q["free"][:, a:b] = self._turned(free, con, start)
            if b < n:  # a gap follows: the filters start again after it
                self._reset()
        self._trim(grid[-1])
        return grid, self._estimate(q["constrained"]), self._estimate(q["free"])

    def _interp(self, s: str, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = self._t[s]
        i = np.clip(np.searchsorted(t, grid, side="right"), 1, t.size - 1)
        eps = 1e-6 / self.rate_hz  # grid k / rate and sample times differ by rounding
        valid = (grid >= t[0] - eps) & (grid <= t[-1] + eps) & (t[i] - t[i - 1] <= self.max_gap_s)
        acc = np.column_stack([np.interp(grid, t, self._acc[s][:, j]) for j in range(3)])
        gyr = np.column_stack([np.interp(grid, t, self._gyr[s][:, j]) for j in range(3)])
        return acc, gyr, valid

    def _turned(self, free: np.ndarray, con: np.ndarray, start: int) -> np.ndarray:
        """The free estimate turned about the vertical to match the constrained one."""
        m = max(2, round(HEADING_MATCH_S * self.rate_hz))
        # match where the relative heading is settled ("joint": one hypothesis left)
        align_at = self._con.settled_at if self._con is not None else None
        if align_at is not None and self._matched < m:
            idx = np.arange(start, start + free.shape[1])
            sel = (idx >= align_at) & (idx < align_at + m)
            if sel.any():
                for k in range(2):
                    h = np.radians(heading_correction_deg(con[k][sel], free[k][sel]))
                    self._match[k] += (np.sin(h).sum(), np.cos(h).sum())
                self._matched += int(sel.sum())
                self._psi = np.arctan2(self._match[:, 0], self._match[:, 1])
        out = np.empty_like(free)
        for k in range(2):
            rz = Rotation.from_rotvec([0.0, 0.0, float(self._psi[k])])
            out[k] = (rz * Rotation.from_quat(free[k], scalar_first=True)).as_quat(
                scalar_first=True
            )
        return out

    def _trim(self, t_done: float) -> None:
        """Drop samples no longer needed (keep the last one at or before ``t_done``)."""
        for s in SEGMENTS:
            t = self._t[s]
            k = max(int(np.searchsorted(t, t_done, side="right")) - 1, 0)
            self._t[s], self._acc[s], self._gyr[s] = t[k:], self._acc[s][k:], self._gyr[s][k:]

    def _estimate(self, q: np.ndarray) -> Estimate:
        n = q.shape[1]
        ang = np.full((n, 4), np.nan)
        ok = np.isfinite(q).all(axis=(0, 2))
        if ok.any():
            qu, qf = q[0][ok], q[1][ok]
            ang[ok, 0] = kinematics.adduction_deg(qu, qf, side=self.side)
            ang[ok, 1:] = kinematics.elbow_angles_deg(qu, qf, side=self.side)
        return Estimate(
            quats={"upper_arm": q[0], "forearm": q[1]},
            angles=ElbowAngles(
                adduction=ang[:, 0], flexion=ang[:, 1], carrying=ang[:, 2], pronation=ang[:, 3]
            ),
        )


def _runs(ok: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of the runs of True in ``ok``."""
    d = np.diff(np.concatenate(([0], ok.astype(np.int8), [0])))
    return [
        (int(a), int(b))
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True)
    ]
