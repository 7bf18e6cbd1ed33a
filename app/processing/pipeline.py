"""Processing a recorded session: raw files -> calibrated, time-synced arm orientations.

``process_session(SESSION)`` does what ``armtrack process`` does, in this order:

1. read ``session.json`` and decode every device's raw ``.mtb`` with its receive times, and put
   the devices on one clock (``app.session.timeline``, ``devices.timesync``);
2. calibrate each sensor (R_SF) from the session's calibration trials, recognised by their
   kind ``"calibration"`` or their names as the guided calibration writes them
   (``calib_forearm``; ``calib_upper_rotation`` + ``calib_upper_abduction``), or take R_SF from
   a calibration file (``calibration=``, ``app.calibration.file``); from the trials, both sensors'
   signals of each calibration movement go in, so the forearm's pronation axis comes from their
   relative angular velocity (``core.calibrate_forearm(upper=...)``, falling back to eq. 2 with
   the reason); then (``refine=True``, the default) both R_SF are refined from the task trials
   (``core.refine_calibration``: the flexion axis from how the elbow flexed), and the report's
   parameters say per axis how far it moved and why (``calibration_refinement_*``,
   ``calibration_notes_*``);
3. for every task trial, resample both IMUs onto one uniform grid (``rate_hz``, default the
   devices' rate) and estimate the upper-arm and forearm orientations twice with
   ``core.estimate_arm``: without the elbow constraint and with it (``adduction_std_deg`` = √R,
   ``method``), then the adduction γ and the ISB elbow angles (``core.kinematics``); the free
   estimate is turned about the vertical to start where the constrained one took hold (a 6D
   filter's heading is arbitrary; see ``_estimate_trial``); online (``offline=False``) the
   constrained estimate is NaN until the constraint took hold (before it the relative heading is
   arbitrary; figure ``constraint_from_s``, a warning when it never did); stretches
   where a device has a gap are not bridged: they stay NaN and each continuous stretch is
   estimated on its own;
4. for every calibration trial, its steps (``TrialResult.steps``: the still phases and each
   repetition's movement phase, found by core's calibration helpers;
   ``app.processing.calibration_phases``), which the review shows as annotations;
5. return a :class:`app.processing.results.ProcessedSession` (``process_session``);
   ``run_process`` also writes it atomically into ``SESSION/processed/``
   (``app.processing.results.write_results``).

Deterministic: the same session and options give byte-identical results. The raw files are only
read. Bad input raises ``UserError`` (one line) before anything is written.

Segments are named ``upper`` / ``forearm`` in sessions and calibration files and ``upper_arm``
/ ``forearm`` in the results (``app.segments``: ``SEGMENTS``, ``RESULT_SEGMENT``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

import core
from app import __version__
from app.calibration.file import Calibration, calibration_mismatches, load_calibration
from app.errors import UserError
from app.processing import windowed
from app.processing.calibration_phases import calibration_phases
from app.processing.derived import heading_correction_deg, rms, xsens_segment_estimate
from app.processing.exposure import session_exposure
from app.processing.model import (
    CalibrationResult,
    DeviceSignals,
    ElbowAngles,
    Estimate,
    ProcessedSession,
    SessionInfo,
    Step,
    TrialResult,
)
from app.processing.results_write import write_results
from app.processing.stale import input_fingerprint
from app.processing.windowed import RunEstimate, estimate_stretch
from app.progress import Progress
from app.segments import RESULT_SEGMENT, SEGMENTS
from app.session.reader import session_folder
from app.session.streamed import give_back_memory
from app.session.timeline import (
    DeviceStream,
    SessionMeta,
    TrialGrid,
    grid_signals,
    load_session_meta,
    load_streams,
)
from core.constraint import METHODS as CORE_METHODS
from core.errors import CalibrationError, InputError
from devices.timesync.resample import uniform_grid

__all__ = [
    "CALIBRATION_TRIALS",
    "METHODS",
    "ProcessOptions",
    "calibration_trials",
    "process_session",
    "run_process",
]

#: calibration trial name -> (session segment it calibrates, role)
CALIBRATION_TRIALS: dict[str, tuple[str, str]] = {
    "calib_forearm": ("forearm", "pronation"),
    "calib_upper_rotation": ("upper", "rotation"),
    "calib_upper_abduction": ("upper", "abduction"),
}
#: constraint methods offered by ``--method`` (core's; see docs/methods/filter-and-constraint.md)
METHODS: tuple[str, ...] = tuple(CORE_METHODS)
MIN_RUN_S = 1.0  # shorter gap-free stretches of a trial are not estimated
MIN_REFINE_S = 10.0  # task-trial stretches shorter than this are not used for the refinement
REFINE_MAX_S = 600.0  # longer task trials (in all) refine the calibration from a piece of them
REFINE_PIECE_S = 300.0  # ... this long, in their middle (see refinement_pieces)
HEADING_MATCH_S = 2.0  # the free estimate's heading is matched to the constrained one over this
MISSING_SAMPLES_OK = 2  # fewer missing samples of a trial (its two ends) give no warning


@dataclass(frozen=True)
class ProcessOptions:
    """Options of ``armtrack process`` (see ``process_session``)."""

    calibration: Path | None = None
    method: str = "joint"  # the paper's method is far off on long trials (docs/methods/accuracy.md)
    adduction_std_deg: float = 10.0
    rate_hz: float | None = None
    offline: bool = True
    max_gap_samples: int = 3
    refine: bool = True  # refine R_SF from the task trials (core.refine_calibration)
    #: user bands of the exposure report (``app.processing.exposure.load_bands``); None: defaults
    bands: dict[str, tuple[float, ...]] | None = None

    def non_default(self) -> str:
        """The ``armtrack process`` options that differ from the defaults, as typed ('' for
        none), e.g. ``--method paper --adduction-std-deg 5``."""
        d = ProcessOptions()
        out = []
        if self.calibration is not None:
            out.append(f"--calibration {self.calibration}")
        if self.method != d.method:
            out.append(f"--method {self.method}")
        if self.adduction_std_deg != d.adduction_std_deg:
            out.append(f"--adduction-std-deg {self.adduction_std_deg:g}")
        if self.rate_hz is not None:
            out.append(f"--rate {self.rate_hz:g}")
        if self.offline != d.offline:
            out.append("--no-offline" if not self.offline else "--offline")
        if self.refine != d.refine:
            out.append("--no-refine" if not self.refine else "--refine")
        return " ".join(out)

    def parameters(self, rate_hz: float, calibration_source: str) -> dict[str, Any]:
        """The parameters as stored in the results (JSON values)."""
        return {
            "options": self.non_default(),
            "method": self.method,
            "adduction_std_deg": self.adduction_std_deg,
            "rate_hz": rate_hz,
            "offline": self.offline,
            "calibration": calibration_source,
            "max_gap_samples": self.max_gap_samples,
            **({"exposure_bands": self.bands} if self.bands is not None else {}),
            "min_run_s": MIN_RUN_S,
            "refine_calibration": self.refine,
            "time_sync": "whole-recording lower-envelope clock model per device, aligned on "
            "hardware sync markers where present (method per device in the sync report)",
        }


def calibration_trials(meta: SessionMeta) -> dict[str, dict[str, Any]]:
    """The session's calibration trials by name (the last one of a name wins: a redo)."""
    out: dict[str, dict[str, Any]] = {}
    for t in meta.trials:
        if t["name"] in CALIBRATION_TRIALS:
            out[t["name"]] = t
        elif t.get("kind") == "calibration":
            raise UserError(
                f"calibration trial {t['name']!r} of {meta.folder} is not one armtrack knows "
                f"(expected {', '.join(CALIBRATION_TRIALS)})"
            )
    return out


def _is_calibration(t: dict[str, Any]) -> bool:
    return t["name"] in CALIBRATION_TRIALS or t.get("kind") == "calibration"


# ------------------------------------------------------------------------------ calibration


def _calib_signals(
    streams: dict[str, DeviceStream],
    trial: dict[str, Any],
    seg: str,
    rate: float,
    opt,
    *,
    with_time: bool = False,
) -> tuple[np.ndarray, ...]:
    """(acc, gyr) of ``seg`` on the grid over a calibration trial: its longest gap-free run
    (and its grid times, session seconds, when ``with_time``)."""
    _, rs = grid_signals(
        {seg: streams[seg]},
        float(trial["start_s"]),
        float(trial["end_s"]),
        rate,
        max_gap_samples=opt.max_gap_samples,
    )
    r = rs[seg]
    ok = r.valid & np.isfinite(r.gyr).all(axis=1) & np.isfinite(r.acc).all(axis=1)
    runs = _runs(ok)
    if not runs:
        raise UserError(
            f"calibration trial {trial['name']!r}: the {seg} sensor has no data in it "
            f"({trial['start_s']:.1f}–{trial['end_s']:.1f} s): record the calibration again"
        )
    a, b = max(runs, key=lambda ab: ab[1] - ab[0])
    if with_time:
        return r.acc[a:b], r.gyr[a:b], r.t[a:b]
    return r.acc[a:b], r.gyr[a:b]


def _calibration_failed(name: str, exc: Exception) -> UserError:
    figure = getattr(exc, "figure", None)
    what = ""
    if figure:
        value, limit = getattr(exc, "value", None), getattr(exc, "limit", None)
        what = f" [quality figure {figure}"
        if value is not None:
            what += f" = {value:.3g}"
        if limit is not None:
            what += f", limit {limit:.3g}"
        what += "]"
    return UserError(
        f"calibration trial {name!r} is unusable: {exc}{what}; redo that calibration movement "
        "(`armtrack calibrate`) or give a calibration file with --calibration"
    )


def _calibrate_from_trials(
    meta: SessionMeta, streams: dict[str, DeviceStream], rate: float, opt: ProcessOptions
) -> tuple[dict[str, CalibrationResult], dict[str, str]]:
    """R_SF per segment from the session's calibration trials, and per segment the notes of the
    functional estimate (why it was or was not used)."""
    trials = calibration_trials(meta)
    if not trials:
        raise UserError(
            f"session {meta.folder} has no calibration trials ({', '.join(CALIBRATION_TRIALS)}): "
            "record them with `armtrack calibrate`, or give a calibration file with --calibration"
        )
    missing = [n for n in CALIBRATION_TRIALS if n not in trials]
    if missing:
        raise UserError(
            f"session {meta.folder} lacks the calibration trial(s) {', '.join(missing)}: "
            "redo the calibration, or give a calibration file with --calibration"
        )
    out: dict[str, CalibrationResult] = {}
    name = "calib_forearm"
    notes: dict[str, str] = {}
    both = {n: _both_signals(streams, trials[n], rate, opt) for n in CALIBRATION_TRIALS}
    fore = None
    if both[name] is not None:  # the functional pronation axis needs both sensors
        ua, ug, fa, fg = both[name]
        try:
            fore = core.calibrate_forearm(fa, fg, rate, side=meta.side, upper=(ua, ug))
        except (CalibrationError, InputError):
            fore = None  # judged again on the forearm's own longest stretch below
    if fore is None:
        acc, gyr = _calib_signals(streams, trials[name], "forearm", rate, opt)
        try:
            fore = core.calibrate_forearm(acc, gyr, rate, side=meta.side)
        except (CalibrationError, InputError) as exc:
            raise _calibration_failed(name, exc) from None
    notes["forearm"] = " ".join(fore.notes)
    out["forearm"] = _session_result("forearm", streams["forearm"], fore, f"session trial {name}")
    names = ("calib_upper_rotation", "calib_upper_abduction")
    upper = None
    if all(both[n] is not None for n in names):
        (ru, rg, rfa, rfg), (bu, bg, bfa, bfg) = both[names[0]], both[names[1]]
        try:
            upper = core.calibrate_upper_arm(
                (ru, rg),
                (bu, bg),
                rate,
                side=meta.side,
                fore=((rfa, rfg), (bfa, bfg)),
                fore_rotation=fore.rotation,
            )
        except (CalibrationError, InputError):
            upper = None
    if upper is None:
        rot = _calib_signals(streams, trials[names[0]], "upper", rate, opt)
        abd = _calib_signals(streams, trials[names[1]], "upper", rate, opt)
        try:
            upper = core.calibrate_upper_arm(rot, abd, rate, side=meta.side)
        except (CalibrationError, InputError) as exc:
            raise _calibration_failed(" + ".join(names), exc) from None
    notes["upper_arm"] = " ".join(upper.notes)
    trials_used = f"session trials {', '.join(names)}"
    out["upper_arm"] = _session_result("upper_arm", streams["upper"], upper, trials_used)
    return out, notes


def _session_result(
    segment: str, stream: DeviceStream, res: Any, trials_used: str
) -> CalibrationResult:
    """The results' record of core's calibration ``res`` of ``segment`` (results spelling) from
    the session's calibration trials (``trials_used`` says which, the method follows)."""
    return CalibrationResult(
        segment=segment,
        device_id=stream.device_id,
        R_SF=np.asarray(res.rotation, dtype=float),
        quality=_quality(res.quality),
        source=f"{trials_used} ({res.method})",
    )


def _both_signals(
    streams: dict[str, DeviceStream], trial: dict[str, Any], rate: float, opt
) -> tuple[np.ndarray, ...] | None:
    """(upper acc, upper gyr, forearm acc, forearm gyr) on the grid over the longest stretch of
    ``trial`` where both sensors have data; None when there is none of at least 2 s."""
    _, rs = grid_signals(
        {s: streams[s] for s in ("upper", "forearm")},
        float(trial["start_s"]),
        float(trial["end_s"]),
        rate,
        max_gap_samples=opt.max_gap_samples,
    )
    ok = np.ones(rs["upper"].acc.shape[0], bool)
    for r in rs.values():
        ok &= r.valid & np.isfinite(r.gyr).all(axis=1) & np.isfinite(r.acc).all(axis=1)
    runs = _runs(ok)
    if not runs:
        return None
    a, b = max(runs, key=lambda ab: ab[1] - ab[0])
    if b - a < 2.0 * rate:
        return None
    u, f = rs["upper"], rs["forearm"]
    return u.acc[a:b], u.gyr[a:b], f.acc[a:b], f.gyr[a:b]


def _refine(
    cals: dict[str, CalibrationResult],
    tasks: list[dict[str, Any]],
    streams: dict[str, DeviceStream],
    rate: float,
    side: str,
    opt: ProcessOptions,
) -> tuple[dict[str, CalibrationResult], dict[str, str]]:
    """R_SF refined from the task trials (``core.refine_calibration``) and, per axis, what it
    did in words (for the report's parameters). Unchanged when no trial has both sensors for
    ``MIN_REFINE_S`` seconds. Task trials longer than ``REFINE_MAX_S`` in all are represented
    by a piece of them (``refinement_pieces``)."""
    tasks = refinement_pieces(tasks)
    parts = [_both_signals(streams, t, rate, opt) for t in tasks]
    used = [(t, p) for t, p in zip(tasks, parts, strict=True) if p is not None]
    used = [(t, p) for t, p in used if p[0].shape[0] >= MIN_REFINE_S * rate]
    if not used:
        why = f"not done: no task trial has {MIN_REFINE_S:.0f} s of both sensors"
        return cals, {"calibration_refinement": why}
    fq = cals["forearm"].quality
    p_std = fq.get("y_functional_std_deg") if fq.get("functional") == 1.0 else None
    try:
        ref = core.refine_calibration(
            [p[0] for _, p in used],
            [p[1] for _, p in used],
            [p[2] for _, p in used],
            [p[3] for _, p in used],
            rate,
            upper_rotation=cals["upper_arm"].R_SF,
            fore_rotation=cals["forearm"].R_SF,
            side=side,
            **({"pronation_std_deg": p_std} if p_std else {}),
        )
    except InputError as exc:
        return cals, {"calibration_refinement": f"not done: {exc}"}
    names = ", ".join(dict.fromkeys(t["name"] for t, _ in used))
    if any(t.get("refinement_piece") for t, _ in used):
        t = used[0][0]
        names += (f" (its {t['end_s'] - t['start_s']:.0f} s from {t['start_s']:.0f} s: the fit's "
                  "cost grows much faster than its length)")  # fmt: skip
    out = dict(cals)
    for seg, rot in (("upper_arm", ref.upper_rotation), ("forearm", ref.fore_rotation)):
        c = cals[seg]
        axes = ("flexion",) if seg == "upper_arm" else ("pronation",)
        q = dict(c.quality)
        for ax in axes:
            a = ref.axes[ax]
            q[f"refined_{ax}_moved_deg"] = round(float(a.moved_deg), 3)
            q[f"refined_{ax}_std_deg"] = round(float(a.std_deg), 3)
            q[f"refined_{ax}_accepted"] = 1.0 if a.accepted else 0.0
        moved = any(ref.axes[ax].accepted for ax in axes)
        src = c.source + (f"; refined from task trials {names}" if moved else "")
        out[seg] = CalibrationResult(c.segment, c.device_id, np.asarray(rot, float), q, src)
    info = {
        f"calibration_refinement_{k}": f"{v.reason} (moved {v.moved_deg:.2f}°)"
        for k, v in ref.axes.items()
    }
    info["calibration_refinement"] = f"from task trials {names}"
    return out, info


def refinement_pieces(tasks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The stretches of the task trials the calibration refinement uses: the trials themselves
    when they last ``REFINE_MAX_S`` or less in all, else one piece of ``REFINE_PIECE_S``
    seconds in the middle of them (marked ``"refinement_piece"``).

    ``core.refine_calibration`` fits a heading offset every 10 s, and its cost grew much faster
    than the data (measured with the numerically differenced Jacobian of before 2026-12-18, on
    simulated daily activities: 300 s 5 s CPU, 600 s 36 s, two trials of 150 s 35 s, an hour
    many minutes; now one solver iteration costs half as much or less, but their number varies),
    while the flexion axis' 1σ is ~0.04° from 300 s already, far below the 1° it must reach to
    be used (docs/methods/long-recordings.md)."""
    spans = [(float(t["start_s"]), float(t["end_s"])) for t in tasks]
    lengths = [b - a for a, b in spans]
    total = sum(lengths)
    if total <= REFINE_MAX_S:
        return tasks
    ends = np.cumsum(lengths)
    i = min(int(np.searchsorted(ends, total / 2, side="right")), len(tasks) - 1)
    a, b = spans[i]
    mid = a + total / 2 - (ends[i] - lengths[i])
    lo = max(a, min(mid - REFINE_PIECE_S / 2, b - REFINE_PIECE_S))
    return [{**tasks[i], "start_s": lo, "end_s": min(b, lo + REFINE_PIECE_S),
             "refinement_piece": True}]  # fmt: skip


def _calibration_steps(
    streams: dict[str, DeviceStream], trial: dict[str, Any], rate: float, opt: ProcessOptions
) -> list[Step]:
    """The still phases and repetitions of a calibration trial
    (``app.processing.calibration_phases``), found on the sensor it calibrates; none when that
    sensor has no usable data in it (the calibration then came from a file, or failed with its
    own message)."""
    seg, movement = CALIBRATION_TRIALS[trial["name"]]
    try:
        acc, gyr, t = _calib_signals(streams, trial, seg, rate, opt, with_time=True)
        return calibration_phases(acc, gyr, t, rate, movement)
    except (UserError, InputError):
        return []


def _quality(q: Any) -> dict[str, float]:
    """Named quality figures as plain floats (core may give a mapping or a dataclass)."""
    if not isinstance(q, dict):
        q = {k: v for k, v in vars(q).items() if not k.startswith("_")}
    out = {}
    for k, v in q.items():
        if isinstance(v, bool | int | float | np.number):
            out[str(k)] = float(v)
    return out


def _check_calibration_file(meta: SessionMeta, path: Path) -> Calibration:
    """The calibration file, checked before anything is decoded: readable, for this side, both
    sensors calibrated (UserError otherwise)."""
    cal = load_calibration(path)
    if cal.side != meta.side:
        raise UserError(
            f"the calibration file {path} is for a {cal.side} arm but session {meta.folder} "
            f"records a {meta.side} arm: give the calibration of this arm"
        )
    for seg in ("upper", "forearm"):
        cal.rotation(seg)  # UserError when the file lacks this sensor
    return cal


def _attached_calibration(meta: SessionMeta) -> Path | None:
    """The calibration file ``armtrack record --calibration FILE`` attached to the session
    (``"attached_calibration"`` in session.json), None without one."""
    entry = meta.raw.get("attached_calibration")
    if not isinstance(entry, dict):
        return None
    return meta.folder / str(entry.get("file") or "calibration.json")


def _calibrate_from_file(
    meta: SessionMeta, streams: dict[str, DeviceStream], path: Path, cal: Calibration
) -> tuple[dict[str, CalibrationResult], list[str]]:
    """R_SF from a calibration file, and the warnings when it was made for another subject or
    with other devices."""
    ids = {seg: streams[seg].device_id for seg in ("upper", "forearm")}
    warnings = calibration_mismatches(cal, path, meta.subject, ids)
    out = {}
    for seg in ("upper", "forearm"):
        sc = cal.sensors[seg]
        dev = streams[seg].device_id
        note = f" (made for device {sc.device_id})" if sc.device_id not in (None, dev) else ""
        out[RESULT_SEGMENT[seg]] = CalibrationResult(
            segment=RESULT_SEGMENT[seg],
            device_id=dev,
            R_SF=np.asarray(cal.rotation(seg), dtype=float),
            quality=_quality(sc.quality),
            source=f"calibration file {path}{note}",
        )
    return out, warnings


# ------------------------------------------------------------------------------- estimation


def _runs(ok: np.ndarray, min_len: int = 2) -> list[tuple[int, int]]:
    """[start, end) of the runs of True in ``ok`` with at least ``min_len`` samples."""
    d = np.diff(np.concatenate(([0], ok.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True) if b - a >= min_len]


def _turn_heading(q: np.ndarray, psi_deg: float) -> np.ndarray:
    """Rz(psi) ⊗ q: segment -> global quaternions [w, x, y, z] turned about global z."""
    rz = Rotation.from_rotvec([0.0, 0.0, np.radians(psi_deg)])
    return (rz * Rotation.from_quat(q, scalar_first=True)).as_quat(scalar_first=True)


def _heading_offset(free: np.ndarray, constrained: np.ndarray) -> float:
    """The constant angle (deg) about the vertical that turns ``free`` onto ``constrained``
    (circular mean of their heading difference over the rows given)."""
    h = np.radians(heading_correction_deg(constrained, free))
    return float(np.degrees(np.arctan2(np.mean(np.sin(h)), np.mean(np.cos(h)))))


def _turn_in_place(q: np.ndarray, psi_deg: float, block: int = 1 << 18) -> None:
    """``q`` (N, 4) turned about the vertical by ``psi_deg``, ``block`` rows at a time."""
    for i in range(0, q.shape[0], block):
        q[i : i + block] = _turn_heading(np.asarray(q[i : i + block], float), psi_deg)


@dataclass
class _TrialArrays:
    """One estimate of a trial being filled run by run: quaternions (N, 4) per segment and the
    angles (N, 4): adduction, flexion, carrying, pronation (NaN where there is no estimate)."""

    upper: np.ndarray
    fore: np.ndarray
    angles: np.ndarray

    @staticmethod
    def nan(n: int, dtype) -> _TrialArrays:
        return _TrialArrays(*(np.full((n, 4), np.nan, dtype=dtype) for _ in range(3)))

    def estimate(self) -> Estimate:
        a = self.angles
        return Estimate(
            quats={"upper_arm": self.upper, "forearm": self.fore},
            angles=ElbowAngles(
                adduction=a[:, 0], flexion=a[:, 1], carrying=a[:, 2], pronation=a[:, 3]
            ),
        )


def _estimate_trial(
    source: Any,
    runs: list[tuple[int, int]],
    n: int,
    rate: float,
    cals: dict[str, CalibrationResult],
    side: str,
    opt: ProcessOptions,
    stats: dict[str, float] | None = None,
    on_window: Any = None,
) -> tuple[Estimate, Estimate, list[int]]:
    """Both estimates over every gap-free run of a trial (NaN elsewhere), and per run the grid
    sample where the constraint took hold (-1: never). ``source(a, b)``: (upper acc, upper gyr,
    forearm acc, forearm gyr) on grid samples a..b-1 (``app.session.timeline.TrialGrid``).

    Before the constraint takes hold (``ArmResult.align_index``; online only: offline it holds
    from the first sample) the two segments' relative heading is arbitrary, so the constrained
    estimate is NaN there (its quaternions and angles), and over a whole run where it never took
    hold. A 6D filter's heading is arbitrary, so without the constraint the two segments' headings
    (and their relative heading) start anywhere. To show what the constraint did (the paper's
    Fig. 4), each segment's free estimate is turned about the vertical by one constant angle so
    that it agrees with the constrained estimate over the first ``HEADING_MATCH_S`` seconds from
    where the constraint took hold; from there on their difference is the drift the constraint
    removed. Nothing observable (inclination, anything within a segment) changes.

    Offline, a run longer than ``app.processing.windowed`` allows in one piece is estimated in
    overlapping windows (bounded memory: each window asks ``source`` for its own samples, and
    the windows are joined straight into the trial's arrays, which are then float32: 8 h of
    both estimates take 280 MB instead of 550); ``stats`` then gets the figures of their joining
    (``_window_figures``), and ``on_window(samples, variant)`` is called after each window.
    """
    windows = [
        opt.offline and windowed.needs_windows(b - a, rate, windowed.WINDOW_S, windowed.OVERLAP_S)
        for a, b in runs
    ]
    dtype = np.float32 if any(windows) else np.float64
    # the free estimate's arrays are made once the first constrained estimate is done: the
    # constrained windows (the larger filter) run beside half of the trial's arrays only
    est = {"constrained": _TrialArrays.nan(n, dtype)}
    held: list[int] = []
    for (a, b), in_windows in zip(runs, windows, strict=True):
        out = {}
        for variant, std in (("constrained", opt.adduction_std_deg), ("free", None)):
            if variant not in est:
                est[variant] = _TrialArrays.nan(n, dtype)
            e = est[variant]
            out[variant] = estimate_stretch(
                lambda i, j, a=a: source(a + i, a + j),
                b - a,
                rate,
                upper_rotation=cals["upper_arm"].R_SF,
                fore_rotation=cals["forearm"].R_SF,
                adduction_std_deg=std,
                method=opt.method,
                offline=opt.offline,
                side=side,
                on_window=None if on_window is None else lambda m, v=variant: on_window(m, v),
                out=(e.upper[a:b], e.fore[a:b]) if in_windows else None,
            )
            _window_figures(stats, out[variant], variant)
        con, free = out["constrained"], out["free"]
        k0 = int(con.align_index)
        k0 = k0 if 0 <= k0 < b - a else -1
        held.append(-1 if k0 < 0 else a + k0)
        c, f = est["constrained"], est["free"]
        if not in_windows:
            f.upper[a:b], f.fore[a:b] = free.upper_quat, free.fore_quat
        # the constrained estimate of the run as estimated (before the constraint held too)
        qcu = c.upper[a:b] if in_windows else con.upper_quat
        qcf = c.fore[a:b] if in_windows else con.fore_quat
        if k0 >= 0:
            m = max(2, round(HEADING_MATCH_S * rate))
            # "joint" constrains from sample 0 but its relative heading is settled only once one
            # heading hypothesis is left: match the free estimate there (else where it held)
            km = int(getattr(con, "settled_index", -1))
            km = km if 0 <= km < b - a - 1 else k0
            for q_free, q_con in ((f.upper[a:b], qcu), (f.fore[a:b], qcf)):
                psi = _heading_offset(
                    np.asarray(q_free[km : km + m], float), np.asarray(q_con[km : km + m], float)
                )
                _turn_in_place(q_free, psi)
        if not in_windows and k0 >= 0:
            c.upper[a + k0 : b], c.fore[a + k0 : b] = qcu[k0:], qcf[k0:]
            c.angles[a + k0 : b, 0] = con.adduction_deg[k0:]  # for ``side``
            c.angles[a + k0 : b, 1:] = con.elbow_deg[k0:]
        elif in_windows:  # joined into the arrays already: kept where the constraint held
            cut = b - a if k0 < 0 else k0
            c.upper[a : a + cut], c.fore[a : a + cut] = np.nan, np.nan
            if k0 >= 0:
                windowed.joined_angles(
                    c.upper[a + k0 : b],
                    c.fore[a + k0 : b],
                    side,
                    c.angles[a + k0 : b, 1:],
                    c.angles[a + k0 : b, 0],
                )
        windowed.joined_angles(f.upper[a:b], f.fore[a:b], side, f.angles[a:b, 1:], f.angles[a:b, 0])
        del out, con, free
    return est["constrained"].estimate(), est["free"].estimate(), held


def _window_figures(stats: dict[str, float] | None, res: Any, variant: str) -> None:
    """Add a windowed estimate's figures to ``stats`` (trial figures): ``estimation_windows``,
    and per variant ``window_seam_max_deg_<variant>`` (largest elbow-orientation difference of
    two windows where they were joined) and, constrained, ``window_unsettled_seams``."""
    if stats is None or not isinstance(res, RunEstimate):
        return
    stats["estimation_windows"] = stats.get("estimation_windows", 0.0) + (
        res.windows if variant == "constrained" else 0
    )
    key = f"window_seam_max_deg_{variant}"
    stats[key] = max(stats.get(key, 0.0), round(res.seam_max_deg, 4))
    if variant == "constrained":
        stats["window_unsettled_seams"] = stats.get("window_unsettled_seams", 0.0) + float(
            res.unsettled_seams
        )


def _xsens_figures(
    grid: np.ndarray,
    est: Estimate,
    signals: list[DeviceSignals],
    cals: dict[str, CalibrationResult],
) -> dict[str, float]:
    """``xsens_difference_deg_<segment>``: RMS angle (deg) between the constrained estimate and
    the device's own orientation (an export's Xsens Quat), heading aligned
    (``app.processing.results.xsens_segment_estimate``); only for devices that had one."""
    out = {}
    for sig in signals:
        cal = cals.get(sig.segment)
        if sig.xsens_quat is None or cal is None:
            continue
        _, diff = xsens_segment_estimate(grid, est.quats[sig.segment], sig, cal.R_SF)
        out[f"xsens_difference_deg_{sig.segment}"] = rms(diff)
    return out


def _signals(streams: dict[str, DeviceStream], start: float, end: float) -> list[DeviceSignals]:
    out = []
    for seg in ("upper", "forearm"):
        s = streams[seg]
        idx = s.window(start, end)  # consecutive: a slice, so the signals are views, not copies
        i = slice(int(idx[0]), int(idx[-1]) + 1) if idx.size else slice(0, 0)
        out.append(
            DeviceSignals(
                device_id=s.device_id,
                segment=RESULT_SEGMENT[seg],
                time_s=s.time_s[i],
                acc=s.acc[i],
                gyr=s.gyr[i],
                mag=None if s.mag is None else s.mag[i],
                xsens_quat=None if s.quat is None else s.quat[i],
            )
        )
    return out


def _close_open_trials(meta: SessionMeta, streams: dict[str, DeviceStream]) -> list[str]:
    """Close the trials left open by a recording that did not end cleanly (``end_s`` null in
    session.json: the recorder was killed or crashed) at the last sample received from any
    device, and add them to ``meta.trials``; session.json is not touched. Returns the warnings
    for the report (one when the recording did not end cleanly, one per closed trial)."""
    warnings = []
    if not meta.complete:
        why = meta.raw.get("end_reason") or "the recorder was killed or crashed"
        warnings.append(f"the recording did not end cleanly ({why})")
    if not meta.open_trials:
        return warnings
    last = max(float(s.time_s[-1]) for s in streams.values() if s.time_s.size)
    for t in meta.open_trials:
        start = float(t["start_s"])
        if last <= start:
            warnings.append(
                f"trial {t['name']!r} was never ended and has no data after its start "
                f"({start:.3f} s): left out"
            )
            continue
        meta.trials.append({**t, "end_s": last, "closed_at_last_sample": True})
        warnings.append(
            f"trial {t['name']!r} was never ended (the recording did not end cleanly): "
            f"closed at the last sample received, {last:.3f} s"
        )
    meta.open_trials = []
    meta.trials.sort(key=lambda t: float(t["start_s"]))
    return warnings


def _sample_counts(
    streams: dict[str, DeviceStream], start: float, end: float
) -> dict[str, tuple[int, int]]:
    """Per arm sensor (upper, forearm): (samples found, samples expected) in [start, end]; the
    expected count is the trial's length at the device's rate."""
    out = {}
    for seg in ("upper", "forearm"):
        s = streams[seg]
        out[seg] = (int(s.window(start, end).size), round((end - start) * s.rate_hz) + 1)
    return out


def _missing_sample_warnings(name: str, counts: dict[str, tuple[int, int]]) -> list[str]:
    """One warning per sensor that lacks more than ``MISSING_SAMPLES_OK`` samples of a trial."""
    out = []
    for seg, (found, expected) in counts.items():
        if expected - found > MISSING_SAMPLES_OK:
            out.append(
                f"trial {name!r}: the {seg} sensor has {found} of {expected} expected samples "
                f"({100.0 * (expected - found) / expected:.0f} % missing: lost frames, a "
                "disconnect or a damaged raw file; `armtrack inspect` shows which)"
            )
    return out


def check_options(opt: ProcessOptions) -> None:
    if opt.method not in METHODS:
        raise UserError(f"--method {opt.method!r}: choose one of {', '.join(METHODS)}")
    std = opt.adduction_std_deg
    if not (isinstance(std, int | float) and math.isfinite(std) and 0 < std <= 90):
        raise UserError(f"--adduction-std-deg {std}: give degrees in (0, 90], e.g. 10")
    if opt.rate_hz is not None and not (math.isfinite(opt.rate_hz) and 1 <= opt.rate_hz <= 2000):
        raise UserError(f"--rate {opt.rate_hz}: give a processing rate in 1..2000 Hz")


def process_session(
    session_dir: Path,
    options: ProcessOptions | None = None,
    *,
    progress: Progress | None = None,
) -> ProcessedSession:
    """Process one session (see the module docstring); nothing is written."""
    opt = options or ProcessOptions()
    check_options(opt)
    meta = load_session_meta(Path(session_dir))
    # a calibration step redone after it was accepted keeps its old trial, marked superseded
    meta.trials = [t for t in meta.trials if not t.get("superseded")]
    names = [t["name"] for t in meta.trials + meta.open_trials if not _is_calibration(t)]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UserError(
            f"session {meta.folder} has more than one trial named {', '.join(map(repr, twice))}: "
            "rename them in session.json (each trial name once) and process again"
        )
    tasks = [t for t in meta.trials + meta.open_trials if not _is_calibration(t)]
    calib_names = calibration_trials(meta)  # raises on unknown calibration kinds early
    cal_path = Path(opt.calibration) if opt.calibration is not None else None
    if cal_path is None and set(calib_names) != set(CALIBRATION_TRIALS):
        # record --calibration FILE, or calibrate --resume (its earlier steps are elsewhere)
        cal_path = _attached_calibration(meta)
    cal_file = _check_calibration_file(meta, cal_path) if cal_path is not None else None
    if cal_path is None and not calib_names:
        raise UserError(
            f"session {meta.folder} has no calibration trials ({', '.join(CALIBRATION_TRIALS)}): "
            "record them with `armtrack calibrate`, or give a calibration file with --calibration"
        )
    if not tasks:
        raise UserError(f"session {meta.folder} has no task trials to process (only calibration)")
    total = sum(float(t["end_s"]) - float(t["start_s"]) for t in meta.trials) + 1.0
    prog = progress or Progress(total, "armtrack process", enabled=False)
    prog.advance("decoding and synchronising the devices")
    streams = load_streams(meta, SEGMENTS)
    warnings = _close_open_trials(meta, streams)
    others = [str(d.get("segment")) for d in meta.devices if d.get("segment") not in SEGMENTS]
    if others:  # nothing is left out silently
        warnings.append(
            f"the device(s) {', '.join(others)} of this session are recorded but not processed "
            "(processing estimates the upper arm and forearm only); their raw data are kept"
        )
    rate = float(opt.rate_hz or streams["forearm"].rate_hz)
    prog.advance("calibrating", 1.0)
    if cal_path is not None and cal_file is not None:
        cals, cal_warnings = _calibrate_from_file(meta, streams, cal_path, cal_file)
        warnings += cal_warnings
        source = f"file {cal_path}"
        notes: dict[str, str] = {}
    else:
        cals, notes = _calibrate_from_trials(meta, streams, rate, opt)
        source = "session calibration trials"
    extra_params = {f"calibration_notes_{k}": v for k, v in notes.items() if v}
    if opt.refine:
        prog.advance("refining the calibration from the task trials")
        cals, info = _refine(cals, [t for t in meta.trials if not _is_calibration(t)],
                             streams, rate, meta.side, opt)  # fmt: skip
        extra_params.update(info)
    trials: list[TrialResult] = []
    for t in meta.trials:
        start, end = float(t["start_s"]), float(t["end_s"])
        kind = "calibration" if _is_calibration(t) else "task"
        if kind == "calibration" and calib_names.get(t["name"]) is not t:
            continue  # an earlier attempt of a step done again: the last one counts
        if kind == "calibration":
            trials.append(
                TrialResult(
                    name=t["name"],
                    kind=kind,
                    start_s=start,
                    end_s=end,
                    time_s=np.zeros(0),
                    constrained=None,
                    free=None,
                    signals=_signals(streams, start, end),
                    steps=_calibration_steps(streams, t, rate, opt),
                )
            )
            prog.advance(f"calibration trial {t['name']}", end - start)
            continue
        prog.advance(f"estimating trial {t['name']}")
        # the grid spans the part of the trial where both devices have data
        g0 = max([start] + [float(streams[s].time_s[0]) for s in ("upper", "forearm")])
        g1 = min([end] + [float(streams[s].time_s[-1]) for s in ("upper", "forearm")])
        tg = TrialGrid(
            {s: streams[s] for s in ("upper", "forearm")},
            g0,
            g1,
            rate,
            max_gap_samples=opt.max_gap_samples,
        )
        grid = tg.grid
        runs = _runs(tg.usable(), max(2, round(MIN_RUN_S * rate)))
        give_back_memory()  # what calibrating left in the heap, before the trial's arrays
        if grid.size < 2:
            raise UserError(
                f"trial {t['name']!r} of {meta.folder} has fewer than two samples at {rate:g} Hz "
                "where both devices have data: nothing to estimate"
            )
        window_stats: dict[str, float] = {}
        shown = [0.0]  # seconds of the trial the progress bar was advanced by, window by window

        def on_window(m: int, variant: str, name: str = t["name"], shown: list = shown) -> None:
            shown[0] += m / rate / 2.0  # two estimates (free, constrained) per sample
            prog.advance(f"estimating trial {name} ({variant}, in windows)", m / rate / 2.0)

        def on_grid(a: int, b: int, tg: TrialGrid = tg) -> tuple[np.ndarray, ...]:
            r = tg.samples(a, b)
            return r["upper"].acc, r["upper"].gyr, r["forearm"].acc, r["forearm"].gyr

        constrained, free, held = _estimate_trial(
            on_grid,
            runs,
            grid.size,
            rate,
            cals,
            meta.side,
            opt,
            window_stats,
            on_window,
        )
        n_trial = max(uniform_grid(start, end, rate).size, grid.size)
        counts = _sample_counts(streams, start, end)
        warnings += _missing_sample_warnings(t["name"], counts)
        est_n = sum(b - a for a, b in runs)
        con_n = int(np.isfinite(constrained.angles.flexion).sum())
        never = [f"{grid[a] - start:.1f}–{grid[b - 1] - start:.1f} s" for (a, b), k in
                 zip(runs, held, strict=True) if k < 0]  # fmt: skip
        if never:
            warnings.append(
                f"trial {t['name']!r}: the elbow constraint never took hold in "
                f"{', '.join(never)} of the trial (too little arm movement): no constrained "
                "estimate there (no elbow angles; constraint_held 0 in the CSV), only the free one"
            )
        signals = _signals(streams, start, end)
        trials.append(
            TrialResult(
                name=t["name"],
                kind=kind,
                start_s=start,
                end_s=end,
                time_s=grid,
                constrained=constrained,
                free=free,
                signals=signals,
                figures={
                    **_xsens_figures(grid, constrained, signals, cals),
                    # of the whole trial (start to end at the processing rate), not only of the
                    # part where both devices have data
                    "estimated_fraction": est_n / n_trial,
                    "gap_free_stretches": float(len(runs)),
                    # where the constraint took hold (s from the trial start; NaN: never)
                    "constraint_from_s": next(
                        (float(grid[k] - start) for k in held if k >= 0), math.nan
                    ),
                    "constrained_fraction": con_n / n_trial,
                    **window_stats,
                    **{
                        f"{seg}_samples_{what}": float(v)
                        for seg, (found, expected) in counts.items()
                        for what, v in (("found", found), ("expected", expected))
                    },
                },
            )
        )
        prog.advance(f"estimated trial {t['name']}", max(0.0, end - start - shown[0]))
        give_back_memory()  # the windows' freed arrays (app.session.streamed)
    info = SessionInfo(
        name=meta.name,
        subject=meta.subject,
        side=meta.side,
        start_time=meta.started_utc,
        devices=[
            {
                "segment": RESULT_SEGMENT.get(d["segment"], d["segment"]),
                "device_id": str(d.get("id")),
                "product_code": (d.get("identity") or {}).get("product_code"),
                "firmware": (d.get("identity") or {}).get("firmware"),
                "rate_hz": (d.get("config") or {}).get("rate_hz"),
            }
            for d in meta.devices
        ],
        extra={
            "complete": meta.complete,
            "time_scale": meta.time_scale,
            "warnings": warnings + [w for s in streams.values() for w in s.warnings],
            # what the results were made from: review and export warn when it changed
            "inputs": input_fingerprint(meta.folder, meta.raw, cal_path),
        },
    )
    sync = {s.device_id: {"segment": s.segment, **s.sync.to_dict()} for s in streams.values()}
    prog.advance("exposure figures")
    return ProcessedSession(
        info=info,
        calibrations=cals,
        sync=sync,
        parameters={**opt.parameters(rate, source), **extra_params},
        trials=trials,
        software_version=__version__,
        exposure=session_exposure(trials, opt.bands),
    )


def run_process(
    session_dir: Path,
    options: ProcessOptions | None = None,
    *,
    progress: Progress | None = None,
) -> tuple[ProcessedSession, Path]:
    """Process ``session_dir`` and write ``SESSION/processed/`` atomically; returns both."""
    session_dir = session_folder(session_dir)
    ps = process_session(session_dir, options, progress=progress)
    if progress is not None:
        progress.advance("writing the results")
    folder = write_results(Path(session_dir), ps)
    if progress is not None:
        progress.close()
    return ps, folder
