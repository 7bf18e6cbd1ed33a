"""A bank of joint arm filters over the unknown relative heading (method "joint").

Why: each segment's heading is arbitrary at the start, so the relative heading of the forearm to
the upper arm is at first unknown over the whole circle, far beyond what one linearised filter can
pull in; a single guess (the grid alignment of ``core.constraint``) can lock onto a wrong heading
that the carrying-angle states then absorb. The bank runs ``bank_size`` joint filters from the first
sample, the forearm turned by ψ_k = 360° k / bank_size (std ``bank_heading_std_deg`` each), all on
the same samples, and weighs them by the likelihood of their constraint innovations:

    ℓ_k += w Σ -½ (ν² / S + ln S),   w = 1 / (rate · bank_corr_s)

(ν, S: innovation and its variance from the kernel), and scores each hypothesis by ℓ_k plus the
prior log-density of its carrying-angle estimates, -½ Σ (c_i / σ_i)² (σ_i: the priors of
``ArmParams``): a wrong relative heading can be explained away only by carrying parameters far
outside what an elbow has, which the tempered innovations alone would under-count. The elbow's
range of motion is evidence too: a hypothesis near the mirror of the true relative heading turns
a flexed forearm into a hyper-extended one, so each sample whose flexion lies outside
[``rom_flexion_deg``] adds -½ w (excess / ``rom_std_deg``)² (this is what separates a heading
from its mirror while the upper arm hangs and γ(ψ + 180°) ≈ -γ(ψ)). The innovations of a real
arm are correlated over about ``bank_corr_s`` (the carrying angle's model error is slow), so each
counts as 1/(rate · corr) of an independent look; counting them as independent would make the
bank decide on noise.
Every ``bank_block_s`` (fixed global sample indices, so stepping and batch agree) hypotheses more
than ``bank_prune`` below the best are dropped, and hypotheses whose forearm-to-upper-arm
orientations are within ``bank_merge_deg`` keep only the likelier one. While several remain, the
output is the likeliest one's; once one remains, the bank costs no more than one filter.

Re-alignment: the filter watches the innovations of its output (settled or not); when their
tempered log-likelihood over the last ``watch_s`` seconds falls below what a consistent filter
would produce by more than ``watch_margin`` (a wrong relative heading shows as innovations far
beyond their variance), a new bank is seeded from the current state at the same offsets, the
current hypothesis among them keeping its place, and the evidence decides again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core import _kernels as kern

__all__ = ["HeadingBank", "Hypothesis"]


@dataclass
class Hypothesis:
    """One filter of the bank: its state, evidence and where it came from."""

    state: object  # core.constraint.ArmState
    ll: float  # tempered log-likelihood since the bank was seeded
    offset: float  # rad: relative heading offset it was seeded with
    lineage: list  # [(sample, ArmState copy)]: the seeds of this hypothesis and its ancestors,
    # to re-run its whole history piece by piece (offline smoothing)
    prm: np.ndarray  # kernel parameters (the carrying part's std differs between variants)


def turn_forearm(state, psi: float, extra_heading_var: float) -> None:
    """Turn the forearm estimate of ``state`` about the vertical by ψ (rad), in place, with its
    error state and covariance, and add ``extra_heading_var`` (rad²) to its heading variance."""
    from core.constraint import rotate_heading

    state.q[1] = rotate_heading(state.q[1], psi)
    c, s = math.cos(psi), math.sin(psi)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.eye(state.P.shape[0])
    t[8:11, 8:11] = rz
    t[14:16, 14:16] = rz[:2, :2]
    state.P = t @ state.P @ t.T
    state.P[10, 10] += extra_heading_var
    state.move[1, :2] = rz[:2, :2] @ state.move[1, :2]


def relative_quats(states) -> np.ndarray:
    """(K, 4) forearm-to-upper-arm quaternions [w, x, y, z] of K states (last sample)."""
    from scipy.spatial.transform import Rotation

    q = np.array([st.q for st in states])  # (K, 2, 4)
    ru = Rotation.from_quat(q[:, 0], scalar_first=True)
    rf = Rotation.from_quat(q[:, 1], scalar_first=True)
    return (ru.inv() * rf).as_quat(scalar_first=True)


def relative_heading_std_deg(state) -> float:
    """Std (deg) of the relative heading of ``state``: the forearm's heading error (global z
    component of its orientation error, state 10) less the upper arm's (state 2)."""
    P = state.P
    return math.degrees(math.sqrt(max(P[2, 2] - 2.0 * P[2, 10] + P[10, 10], 0.0)))


def pairwise_angle_deg(rel: np.ndarray) -> np.ndarray:
    """(K, K) angles (deg) between K relative orientations given as unit quaternions."""
    dots = np.clip(np.abs(rel @ rel.T), 0.0, 1.0)
    return np.degrees(2.0 * np.arccos(dots))


class HeadingBank:
    """The hypotheses of the joint filter (see the module docstring); used by ``ArmFilter``."""

    def __init__(
        self, rate_hz: float, params, prm: np.ndarray, nc: int, side: str = "right"
    ) -> None:
        self.rate_hz = rate_hz
        self.p = params
        self.prm = prm
        # variants of the carrying part's std (the arm's carrying angle is more or less random):
        # each heading hypothesis runs once per variant and the evidence chooses
        self._variants = []
        for ou_deg in params.carry_ou_variants_deg or (params.carry_ou_std_deg,):
            v = prm.copy()
            v[kern.P_CARRY_OU_STD] = math.sin(math.radians(ou_deg))
            self._variants.append((ou_deg, v))
        self.nc = nc
        self.hyps: list[Hypothesis] = []
        self.seen = 0  # samples processed
        self.settled_at: int | None = None  # first sample after which one hypothesis was left
        # first sample at which the likeliest hypothesis led every distinct rival (farther than
        # ``bank_distinct_deg`` and than ``bank_distinct_sigma`` stds of its own relative
        # heading) by ``bank_commit``: from there the estimate is committed
        self.committed_at: int | None = None
        self.block = max(1, round(params.bank_block_s * rate_hz))
        self.weight = min(1.0, 1.0 / (rate_hz * params.bank_corr_s))
        self.realignments: list[int] = []  # samples at which a new bank was seeded
        self.switches: list[tuple[int, float]] = []  # (sample, offset) where the output jumped
        self._watch: list[float] = []  # settled: per block, the excess of the evidence
        self._partial = 0.0  # settled: excess of the block under way
        self._committed = False  # the bank of the latest seed has committed
        self._best_id: int | None = None
        self._carry_std = np.array([
            math.sin(math.radians(params.carry_init_std_deg)),
            params.carry_slope_init_std,
            params.carry_pron_init_std,
            math.sin(math.radians(params.carry_ou_std_deg)),
        ])  # fmt: skip
        self._carry_prior = np.diag(self._carry_std**2)
        from core.constraint import carry_prior_mean

        self._carry_mean = carry_prior_mean(params, 4, side)

    # --- seeding ---
    def seed(self, base, at: int, lineage: list | None = None) -> None:
        """Seed ``bank_size`` hypotheses from ``base`` (an ArmState) at sample ``at``; offset 0
        keeps ``base`` as it is (no extra variance), the others turn the forearm."""
        k = max(1, int(self.p.bank_size))
        var = math.radians(self.p.bank_heading_std_deg) ** 2
        self.hyps = []
        for ou_deg, prm in self._variants:
            for i in range(k):
                st = base.copy()
                off = 2.0 * math.pi * i / k
                if off > math.pi:
                    off -= 2.0 * math.pi
                if i > 0 or lineage is None:
                    turn_forearm(st, off, var if k > 1 else 0.0)
                if st.carry.size >= 4:
                    r_var = math.sin(math.radians(ou_deg)) ** 2
                    st.P[19, 19] = min(st.P[19, 19], r_var) if lineage else r_var
                self.hyps.append(Hypothesis(st, 0.0, off, [*(lineage or []), (at, st.copy())], prm))
        self._watch = []
        self._partial = 0.0
        self._committed = False

    @property
    def best(self) -> Hypothesis:
        return max(self.hyps, key=self.score)

    def score(self, h: Hypothesis) -> float:
        """Tempered innovation log-likelihood plus the prior log-density of the carrying states."""
        c = h.state.carry
        std = self._carry_std[: c.size].copy()
        if c.size >= 4:
            std[3] = h.prm[kern.P_CARRY_OU_STD]  # the variant's own
        return h.ll - 0.5 * float(np.sum(((c - self._carry_mean[: c.size]) / std) ** 2))

    # --- running ---
    def run(self, acc: np.ndarray, gyr: np.ndarray, predict_first: bool):
        """Run the hypotheses over (2, M, 3) segment-frame samples; returns the output chunk."""
        from core.constraint import _concat

        m = acc.shape[1]
        parts = []
        pos = 0
        while pos < m:
            if len(self.hyps) == 1:
                ch = self._run_settled(acc[:, pos:], gyr[:, pos:], predict_first)
            else:
                end = min(m, pos + self._to_boundary())
                ch = self._run_bank(acc[:, pos:end], gyr[:, pos:end], predict_first)
            parts.append(ch)
            predict_first = True
            pos += ch.q.shape[1]
        return _concat(*parts)

    def _run_bank(self, acc, gyr, predict_first: bool):
        """Every hypothesis over samples that end at or before the next block boundary."""
        from core.constraint import run_chunk

        chunks = []
        for h in self.hyps:
            ch = run_chunk(h.state, acc, gyr, self.rate_hz, h.prm, kern.METHOD_JOINT,
                           predict_first)  # fmt: skip
            h.ll += float(np.sum(self._sample_loglik(ch)))
            chunks.append(ch)
        best = int(np.argmax([self.score(h) for h in self.hyps]))
        self._note_best(best)
        # the watch follows the output also while several hypotheses remain (all may be wrong)
        fired = self._watch_fires(chunks[best]) if self._watching() and self._committed else None
        self.seen += acc.shape[1]
        if fired is not None:
            self._reseed(self.hyps[best])
        elif self.seen % self.block == 0:
            self._prune()
        return chunks[best]

    def _run_settled(self, acc, gyr, predict_first: bool):
        """One hypothesis left: one run over all samples; the watch checks it afterwards, and if
        it fires inside, the run is cut there (re-run from the saved state) and a bank seeded."""
        from core.constraint import _slice, run_chunk

        h = self.hyps[0]
        saved = h.state.copy() if self._watching() else None
        ch = run_chunk(h.state, acc, gyr, self.rate_hz, h.prm, kern.METHOD_JOINT,
                       predict_first)  # fmt: skip
        m = acc.shape[1]
        h.ll += float(np.sum(self._sample_loglik(ch)))
        cut = self._watch_fires(ch) if saved is not None else None
        if cut is None:
            self.seen += m
            return ch
        # the state at the cut: run again from the saved state up to it (same samples, same result)
        h.state = saved
        head = run_chunk(h.state, acc[:, :cut], gyr[:, :cut], self.rate_hz, h.prm,
                         kern.METHOD_JOINT, predict_first)  # fmt: skip
        self.seen += cut
        self._reseed(h)
        return _slice(ch, 0, cut) if head.q.shape[1] == cut else head

    def _reseed(self, h: Hypothesis) -> None:
        """The watch fired: a new bank around ``h``'s state (the heading it had among them)."""
        self.realignments.append(self.seen)
        base = h.state.copy()
        # the carrying estimates were learnt under the heading now in doubt: back to the prior
        nc = base.carry.size
        base.carry[:] = self._carry_mean[:nc]
        base.P[16:, :] = 0.0
        base.P[:, 16:] = 0.0
        base.P[16:, 16:] = self._carry_prior[:nc, :nc]
        self.seed(base, self.seen, h.lineage)
        self._best_id = id(self.hyps[0])

    def _to_boundary(self) -> int:
        return self.block - self.seen % self.block

    def _watching(self) -> bool:
        return self.p.watch_s > 0 and self.p.bank_size > 1

    def _sample_terms(self, ch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per sample: ½ w (range-of-motion excess)², where the constraint applied, and there
        its normalised innovation ν²/S (w: the tempering weight)."""
        rom = 0.5 * self.weight * self._rom_excess(ch.flexion) ** 2
        ok = np.isfinite(ch.innov) & (ch.innov_var > 0)
        return rom, ok, ch.innov[ok] ** 2 / ch.innov_var[ok]

    def _sample_loglik(self, ch) -> np.ndarray:
        """Per sample: tempered log-likelihood of the constraint innovation and range of motion,
        -½ w (ν²/S + ln S + excess²)."""
        rom, ok, nis = self._sample_terms(ch)
        ll = -rom
        ll[ok] -= 0.5 * self.weight * (nis + np.log(ch.innov_var[ok]))
        return ll

    def _sample_excess(self, ch) -> np.ndarray:
        """Per sample: how far the evidence exceeds what a consistent filter gives (tempered):
        ½ w (ν²/S - 1) for the constraint innovation and ½ w (range-of-motion excess)²."""
        rom, ok, nis = self._sample_terms(ch)
        ex = rom.copy()
        ex[ok] += 0.5 * self.weight * (nis - 1.0)
        return ex

    def _rom_excess(self, flexion_rad: np.ndarray) -> np.ndarray:
        """Per sample: flexion outside the range of motion, in units of ``rom_std_deg``."""
        flex = np.degrees(flexion_rad)
        lo, hi = self.p.rom_flexion_deg
        return (np.maximum(lo - flex, 0.0) + np.maximum(flex - hi, 0.0)) / self.p.rom_std_deg

    def _note_best(self, best: int) -> None:
        h = self.hyps[best]
        if self._best_id is not None and id(h) != self._best_id:
            self.switches.append((self.seen, h.offset))
        self._best_id = id(h)

    def _prune(self) -> None:
        """At a block boundary: drop unlikely hypotheses, merge coinciding ones, note settling."""
        scores = {id(h): self.score(h) for h in self.hyps}
        top = max(scores.values())
        self.hyps = [h for h in self.hyps if scores[id(h)] >= top - self.p.bank_prune]
        self.hyps.sort(key=lambda h: -scores[id(h)])
        ang = pairwise_angle_deg(relative_quats([h.state for h in self.hyps]))
        keep: list[int] = []
        for i in range(len(self.hyps)):
            if all(ang[i, j] > self.p.bank_merge_deg for j in keep):
                keep.append(i)
        self.hyps = [self.hyps[i] for i in keep]
        if not self._committed:
            spread = self.p.bank_distinct_sigma * relative_heading_std_deg(self.hyps[0].state)
            distinct = max(self.p.bank_distinct_deg, spread)
            rivals = [scores[id(self.hyps[i])] for i in range(1, len(self.hyps))
                      if ang[keep[0], keep[i]] > distinct]  # fmt: skip
            lead = scores[id(self.hyps[0])] - max(rivals, default=-np.inf)
            if lead >= self.p.bank_commit:
                self._committed = True  # from here the watch judges the output
                if self.committed_at is None:
                    self.committed_at = self.seen - 1
        if len(self.hyps) == 1:
            self._best_id = id(self.hyps[0])
            if self.settled_at is None:
                self.settled_at = self.seen - 1

    def _watch_fires(self, ch) -> int | None:
        """Feed the chunk's per-sample excess into the rolling window of block sums (blocks at
        fixed global sample indices); returns the chunk-local sample count after which the window
        first exceeds ``watch_margin`` (at a block end), or None."""
        ex = self._sample_excess(ch)
        m = ex.size
        nblocks = max(1, round(self.p.watch_s / self.p.bank_block_s))
        first = self._to_boundary()  # samples until the current block ends
        ends = np.arange(first, m + 1, self.block)  # chunk-local ends of complete blocks
        csum = np.concatenate([[0.0], np.cumsum(ex)])
        starts = np.concatenate([[0], ends[:-1]])
        sums = csum[ends] - csum[starts]
        if ends.size:
            sums[0] += self._partial
        window = list(self._watch)
        for i, v in enumerate(sums):
            window.append(float(v))
            if len(window) > nblocks:
                window.pop(0)
            if len(window) == nblocks and sum(window) > self.p.watch_margin:
                return int(ends[i])
        self._watch = window
        tail_from = int(ends[-1]) if ends.size else 0
        self._partial = (0.0 if ends.size else self._partial) + float(csum[m] - csum[tail_from])
        return None
