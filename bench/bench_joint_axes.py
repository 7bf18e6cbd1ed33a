"""``core.joint_axes.fit_elbow_axes``: speed and agreement against an earlier implementation.

The fits ``armtrack process`` runs for a subject's calibration (``bench.population``'s
``product_calibration``: the functional pronation axis from the pronation movement, the
functional flexion axis from the calibration movements, and the refinement's flexion and
pronation fits on the task trials eating + morning) are recorded with their inputs, then each
is run again by the current ``fit_elbow_axes`` and by the one of git revision ``--against``
(default ``ea58e5d``: the last numerically differenced Jacobian), on the same inputs. Printed per
fit and in all: the CPU time (s) of each (the least of ``--repeat`` runs; BLAS on one thread, so
the figure is the method's, not how busy the machine's other cores are), the speed-up, per axis
its 1σ and the angle between the axes the two give (deg), the relative difference of their 1σ,
and how many of ``AxisFit.as_dict``'s figures differ at their printed precision.

An axis counts as *determined* when its 1σ is at most ``MAX_STD_DEG`` (1°, the bound under which
the product uses a functional axis); the other is not observable from that movement (e.g. the
flexion axis in the pronation movement, 1σ of thousands of degrees), its fit wanders along a flat
valley until the solver's evaluation limit, and where it ends depends on rounding: its
difference is shown but judged against its 1σ, not against the 0.01° the determined axes must
keep. Subjects: ``draw_subject`` seeds of the tuning set (``bench.population.TUNING_SEEDS``;
nothing is tuned here).

``--lengths S,S,...``: how the cost grows with the recording, on one daily-activities (``adl``)
trial of the first subject cut to each length (s): the refinement's flexion fit
(``functional_flexion_axis``'s call: knots every 10 s, flexion azimuth only), both codes.

    nice -n 10 .venv/bin/python bench/bench_joint_axes.py [--subjects N] [--repeat R]
        [--against REV]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import types
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: CPU time of the method
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import core.functional_calibration as fc  # noqa: E402
from bench.population import TUNING_SEEDS, product_calibration, subject_session  # noqa: E402
from core import joint_axes  # noqa: E402

#: what the result must keep (issue #13): determined axes within this of the earlier code (deg)
AXIS_TOLERANCE_DEG = 0.01
#: an axis is determined when its 1σ is at most this (deg; core.functional_calibration)
MAX_STD_DEG = fc.MAX_STD_DEG


def _module_at(rev: str):
    """``core/joint_axes.py`` as it was at git revision ``rev``, imported as its own module."""
    src = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{rev}:core/joint_axes.py"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    mod = types.ModuleType(f"joint_axes_at_{rev}")
    sys.modules[mod.__name__] = mod  # dataclasses look their module up
    exec(compile(src, f"{rev}:core/joint_axes.py", "exec"), mod.__dict__)
    return mod


def recorded_fits(subject: int) -> list[tuple[str, tuple, dict]]:
    """The ``fit_elbow_axes`` calls of the subject's product calibration, with their inputs."""
    calls: list[tuple[str, tuple, dict]] = []
    fit = fc.fit_elbow_axes

    def record(trials, *args, **kwargs):
        calls.append((_label(trials, kwargs), (trials, *args), kwargs))
        return fit(trials, *args, **kwargs)

    fc.fit_elbow_axes = record
    try:
        calib, tasks, rate, side, _, _ = subject_session(subject)
        product_calibration(calib, tasks, rate, side)
    finally:
        fc.fit_elbow_axes = fit
    return calls


def _label(trials, kwargs) -> str:
    what = "flexion" if kwargs.get("fit_j2") is False else "both axes"
    n = sum(t.gyr_upper.shape[0] for t in trials)
    return f"{what}, {len(trials)} trial(s), {n / trials[0].rate_hz:.0f} s"


def _timed(repeat: int, fn, *args, **kwargs):
    best = np.inf
    for _ in range(repeat):
        t0 = time.process_time()
        out = fn(*args, **kwargs)
        best = min(best, time.process_time() - t0)
    return out, best


def _figures_differing(a, b) -> int:
    da, db = a.as_dict(), b.as_dict()
    return sum(da[k] != db[k] for k in da)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    c = abs(float(a @ b)) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(min(1.0, c))))


def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-12) if (a or b) else 0.0


def _counted(mod, *args, **kwargs):
    """``mod.fit_elbow_axes(...)``, its CPU time (s) and the solver's iterations (Jacobians) in
    both of its solves."""
    real, jevs = mod.least_squares, []

    def counting(*a, **k):
        sol = real(*a, **k)
        jevs.append(sol.njev)
        return sol

    mod.least_squares = counting
    try:
        fit, sec = _timed(1, mod.fit_elbow_axes, *args, **kwargs)
    finally:
        mod.least_squares = real
    return fit, sec, sum(jevs)


def lengths(seconds: list[float], old) -> None:
    """CPU time of the refinement's flexion fit against the recording's length, in all and per
    solver iteration (the number of iterations depends on the path each code's Jacobian takes
    the solver along, the cost of one on the code)."""
    from bench.population import RATE, _trial_seed
    from core.armsim import draw_subject

    subject = TUNING_SEEDS[0]
    model = draw_subject(subject)
    tr = model.simulate("adl", RATE, _trial_seed(subject, "adl"), duration_s=max(seconds))
    ru, rf = model.upper_rotation, model.fore_rotation
    kw = dict(j1_perpendicular_to=ru[:, 1], fit_j2=False, knot_s=fc.TASK_KNOT_S)
    print(f"cost against length (CPU s): subject {subject}, adl, flexion fit, knots every 10 s")
    print(f"{'length s':>8} {'before':>8} {'iter.':>6} {'ms/iter.':>8}   {'now':>6} {'iter.':>6} "
          f"{'ms/iter.':>8} {'speed-up':>8} {'Δj1 °':>8}")  # fmt: skip
    for sec in seconds:
        n = int(sec * RATE)
        up, fo = tr.upper, tr.fore
        jt = fc.joint_trial(up.acc[:n], up.gyr[:n], fo.acc[:n], fo.gyr[:n], RATE)
        f_old, t_old, i_old = _counted(old, [jt], ru[:, 0], rf[:, 1], **kw)
        f_new, t_new, i_new = _counted(joint_axes, [jt], ru[:, 0], rf[:, 1], **kw)
        print(
            f"{sec:8.0f} {t_old:8.2f} {i_old:6d} {1e3 * t_old / i_old:8.1f}   {t_new:6.2f} "
            f"{i_new:6d} {1e3 * t_new / i_new:8.1f} {t_old / t_new:7.1f}× "
            f"{_angle(f_new.j1, f_old.j1):8.5f}"
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=3, help="tuning-set subjects (default 3)")
    ap.add_argument("--repeat", type=int, default=2, help="runs per fit, the least counts")
    ap.add_argument("--against", default="ea58e5d", help="git revision to compare with")
    ap.add_argument("--lengths", default="", help="also: adl trial lengths (s), e.g. 150,300,600")
    args = ap.parse_args(argv)
    old = _module_at(args.against)
    if args.lengths:
        lengths([float(x) for x in args.lengths.split(",")], old)
    if args.subjects:
        subjects(args.subjects, old, args.repeat, args.against)
    return 0


def subjects(count: int, old, repeat: int, against: str) -> None:
    """Every fit of the product's calibration of ``count`` tuning-set subjects, both codes."""
    print(f"fit_elbow_axes: this tree against {against} (CPU s, same inputs)")
    head = f"{'subject':>7} {'fit':<30} {'before':>7} {'now':>6} {'speed-up':>8}"
    print(head + f" {'σ1 °':>9} {'Δj1 °':>8} {'σ2 °':>6} {'Δj2 °':>8} {'Δσ1':>5} {'Δσ2':>5} figs")
    tot_old = tot_new = 0.0
    worst = {True: 0.0, False: 0.0}  # determined axes: angle (deg); others: angle / 1σ
    worst_std = 0.0
    for subject in TUNING_SEEDS[:count]:
        for label, a, kw in recorded_fits(subject):
            f_old, t_old = _timed(repeat, old.fit_elbow_axes, *a, **kw)
            f_new, t_new = _timed(repeat, joint_axes.fit_elbow_axes, *a, **kw)
            tot_old, tot_new = tot_old + t_old, tot_new + t_new
            cells = []
            for j, std in (("j1", "j1_std_deg"), ("j2", "j2_std_deg")):
                d, sd = _angle(getattr(f_new, j), getattr(f_old, j)), getattr(f_old, std)
                if sd > 0.0:  # an axis kept at its start has 1σ 0
                    det = sd <= MAX_STD_DEG
                    worst[det] = max(worst[det], d if det else d / sd)
                    worst_std = max(worst_std, _rel(getattr(f_new, std), sd)) if det else worst_std
                cells += [f"{sd:9.3f}" if sd < 1e4 else f"{sd:9.2e}", f"{d:8.5f}"]
            s1 = _rel(f_new.j1_std_deg, f_old.j1_std_deg)
            s2 = _rel(f_new.j2_std_deg, f_old.j2_std_deg)
            print(
                f"{subject:>7} {label:<30} {t_old:7.2f} {t_new:6.2f} {t_old / t_new:7.1f}× "
                f"{cells[0]} {cells[1]} {cells[2][3:]} {cells[3]} {s1:5.1%} {s2:5.1%} "
                f"{_figures_differing(f_new, f_old):>4}"
            )
    ok = "ok" if worst[True] <= AXIS_TOLERANCE_DEG else "MISSED"
    print(
        f"in all: {tot_old:.1f} s before, {tot_new:.1f} s now: {tot_old / tot_new:.1f}× faster. "
        f"Determined axes (1σ ≤ {MAX_STD_DEG:.0f}°) agree within {worst[True]:.5f}° "
        f"(≤ {AXIS_TOLERANCE_DEG}° {ok}), their 1σ within {worst_std:.1%}; undetermined axes "
        f"within {worst[False]:.2g} of their 1σ"
    )


if __name__ == "__main__":
    raise SystemExit(main())
