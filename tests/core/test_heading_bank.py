"""core.heading_bank: the joint filter's hypotheses of the relative heading.

Driven on simulated subjects of ``core.armsim.draw_subject`` (tuning-set seeds 1000-1019 of
bench/population.py are never used here, nor the test set 2000-2029)."""

from __future__ import annotations

import numpy as np
import pytest

from core import estimate_arm
from core.armsim import draw_subject
from core.constraint import ArmFilter, ArmParams
from core.heading_bank import turn_forearm
from core.kinematics import relative_orientation_error_deg


@pytest.fixture(scope="module")
def subject_trial():
    model = draw_subject(7)
    tr = model.simulate("eating", 100.0, seed=3)
    acc = np.stack([tr.upper.acc @ model.upper_rotation, tr.fore.acc @ model.fore_rotation])
    gyr = np.stack([tr.upper.gyr @ model.upper_rotation, tr.fore.gyr @ model.fore_rotation])
    return model, tr, acc, gyr


def _err(q, tr, a=0, b=None):
    return relative_orientation_error_deg(
        q[0], q[1], tr.upper.segment_quat[a:b], tr.fore.segment_quat[a:b]
    )


def test_usable_from_the_start(subject_trial):
    """Every initial relative heading is a hypothesis, so no start-up alignment is waited for,
    and while the arm is still in the initial pose (the first 4 s) the prior of the carrying
    angle picks an ordinary elbow: the constrained estimate is usable from the first second.
    Through the first flexions the carrying angle of this arm (11-17° at 60-70° flexion, where
    the prior expects 3°) costs up to 17° for a few seconds, and from 10 s on it is within 5°.
    Measured: 5-6° in the initial pose (78-96° with the zero-mean prior of the release before),
    15-17° at 6-10 s (2-5° before), RMS 4.6° from 10 s on (3.8° before)."""
    _model, tr, acc, gyr = subject_trial
    f = ArmFilter(100.0, method="joint")
    out = f.update_batch(acc, gyr)
    err = _err(out.q, tr)
    assert np.all(np.isfinite(err))
    assert np.sqrt(np.mean(err[100:400] ** 2)) < 10.0  # 1-4 s, the initial pose
    assert err[400:1000].max() < 25.0  # the first flexions
    assert np.sqrt(np.mean(err[1000:] ** 2)) < 5.0
    assert f.bank.committed_at is not None and len(f.bank.hyps) < f.params.bank_size


@pytest.mark.parametrize("subject", [1005, 1007, 1008])  # tuning subjects
def test_an_eight_second_trial_commits(subject):
    """Rivals within 4 stds of the leader's own relative heading are its spread, not rivals:
    8 s of eating (the arm moves from 4.2 s) commit to the right heading, where the fixed 20°
    alone leaves the trial undecided (NaN in processing)."""
    model = draw_subject(subject)
    tr = model.simulate("eating", 100.0, seed=subject * 7)
    n = 800
    acc = np.stack([tr.upper.acc[:n] @ model.upper_rotation, tr.fore.acc[:n] @ model.fore_rotation])
    gyr = np.stack([tr.upper.gyr[:n] @ model.upper_rotation, tr.fore.gyr[:n] @ model.fore_rotation])
    committed = {}
    for sigma in (3.0, 0.0):
        f = ArmFilter(100.0, method="joint", params=ArmParams(bank_distinct_sigma=sigma))
        out = f.update_batch(acc, gyr)
        committed[sigma] = f.bank.committed_at
        if sigma == ArmParams().bank_distinct_sigma:  # the default
            assert np.sqrt(np.mean(_err(out.q[:, n - 50 :], tr, n - 50, n) ** 2)) < 10.0  # right
    assert committed[3.0] is not None and committed[3.0] < n
    assert committed[0.0] is None


def test_a_wrong_relative_heading_is_noticed_and_undone(subject_trial):
    """A committed filter whose forearm heading is turned by 120° in every remaining hypothesis
    (as if it had locked onto a wrong heading) sees its innovations and range of motion turn
    against it, seeds a new bank and comes back to the true relative heading."""
    _model, tr, acc, gyr = subject_trial
    f = ArmFilter(100.0, method="joint")
    k = 6000
    f.update_batch(acc[:, :k], gyr[:, :k])
    assert f.bank.committed_at is not None
    for h in f.bank.hyps:
        turn_forearm(h.state, np.radians(120.0), 0.0)
    out = f.update_batch(acc[:, k:], gyr[:, k:])
    err = _err(out.q, tr, k)
    assert f.bank.realignments and f.bank.realignments[0] < k + 1500  # within 15 s
    assert np.sqrt(np.mean(err[-1000:] ** 2)) < 12.0  # measured 9.8° (4.3° before the injection)
    assert np.median(err[:20]) > 60.0  # the injected error was there to begin with


def test_no_realignment_on_a_consistent_trial(subject_trial):
    """On an ordinary trial the watch stays quiet (a false alarm costs a bank's run time)."""
    _model, _tr, acc, gyr = subject_trial
    f = ArmFilter(100.0, method="joint")
    f.update_batch(acc, gyr)
    assert f.bank.realignments == []


def test_offline_follows_the_winner_and_stays_finite(subject_trial):
    model, tr, _acc, _gyr = subject_trial
    r = estimate_arm(tr.upper.acc, tr.upper.gyr, tr.fore.acc, tr.fore.gyr, 100.0,
                     upper_rotation=model.upper_rotation, fore_rotation=model.fore_rotation,
                     method="joint", offline=True)  # fmt: skip
    err = relative_orientation_error_deg(r.upper_quat, r.fore_quat, tr.upper.segment_quat,
                                         tr.fore.segment_quat)  # fmt: skip
    assert r.align_index == 0 and r.committed_index > 0
    assert np.sqrt(np.mean(err[1000:] ** 2)) < 5.0


def test_the_carrying_angle_prior_is_the_anatomical_line():
    """The prior mean of the carrying-angle states is the line through the valgus angle in
    extension (``carry_init_deg``) and the angle at 135° flexion (``carry_flexed_deg``), in the
    filter's convention sin γ = c0 + c1 φ (γ = adduction = -carrying angle); every filter of the
    bank starts there and is scored against it, so while the data cannot tell the relative
    heading (arm hanging, elbow nearly straight) the likeliest is the one with an ordinary elbow
    rather than one with a straight one (the zero-mean prior of the previous release)."""
    from core.constraint import JOINT_NC, carry_prior_mean, initial_state
    from core.heading_bank import HeadingBank, Hypothesis

    p = ArmParams(carry_init_deg=12.0, carry_flexed_deg=-6.0)
    mean = carry_prior_mean(p, JOINT_NC)
    sin_gamma = lambda flex_deg: mean[0] + mean[1] * np.radians(flex_deg)  # noqa: E731
    assert sin_gamma(0.0) == pytest.approx(-np.sin(np.radians(12.0)), abs=1e-12)
    assert sin_gamma(135.0) == pytest.approx(np.sin(np.radians(6.0)), abs=1e-12)
    assert mean[2:].tolist() == [0.0, 0.0]  # pronation slope and motion part: zero mean
    # a left arm's x axes are mirrored and negated: there γ = +carrying angle
    assert carry_prior_mean(p, JOINT_NC, "left").tolist() == (-mean).tolist()
    g = np.array([0, 0, 9.81])
    assert initial_state(g, g, p, JOINT_NC, "left").carry.tolist() == (-mean).tolist()
    st = initial_state(g, g, p, JOINT_NC)
    assert st.carry.tolist() == mean.tolist()
    bank = HeadingBank(100.0, p, ArmFilter(100.0, method="joint", params=p).prm, JOINT_NC)
    off = st.copy()
    off.carry[0] += np.sin(np.radians(15.0))
    at_mean, off_mean = (Hypothesis(s, 0.0, 0.0, [], bank.prm) for s in (st, off))
    assert bank.score(at_mean) == pytest.approx(0.0, abs=1e-12)
    assert bank.score(off_mean) < -0.4  # 15° off a 15° std: -½ (sin 15° / sin 15°)²
