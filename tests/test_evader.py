"""Type II singularity evader (paper sec. V.B, eqs. 19-25) driven by scripted scores: no robot needed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controlcore.dmp import DMP, design_msd
from controlcore.evader import DIRECTIONS, Evader, EvaderParams
from controlcore.kinematics import evaluate_pose, omega_angles, omega_min

DT = 0.01  # the control period [s], the controller's dt_s
ABOVE = 0.1  # |det J_D| well above the 0.015 limit
T1_END = np.array([0.0166, 0.7076, 0.150447, 0.316777])  # lab T1 pose nearest the singularity


class Scripted:
    """A score callback: fixed inside flags and Omega per candidate, recording what it was asked."""

    def __init__(self, inside=(True, True, True, True), omega=(0.0, 0.0, 0.0, 0.0)) -> None:
        self.inside = np.array(inside, dtype=bool)
        self.omega = np.array(omega, dtype=float)
        self.asked: list[np.ndarray] = []

    def __call__(self, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.asked.append(np.array(candidates, copy=True))
        return self.inside.copy(), self.omega.copy()


def test_errors_are_normalised_to_the_limits():
    ev = Evader(dt_s=DT)
    e_om, e_j = ev.errors(1.5, -0.012)
    assert e_om == pytest.approx(0.25)  # eq. 19
    assert e_j == pytest.approx(0.2)  # eq. 21, on |det J_D|


def test_inactive_above_both_limits():
    ev = Evader(dt_s=DT)
    score = Scripted()
    for om, det in [(3.0, 0.02), (2.0, 0.015), (10.0, -0.5), (2.5, 0.03)]:
        f = ev.update(om, (2, 3), det, score)
        np.testing.assert_array_equal(f, np.zeros(4))
        assert not ev.active
    np.testing.assert_array_equal(ev.int_omega, np.zeros(4))
    np.testing.assert_array_equal(ev.int_det, np.zeros(4))
    assert score.asked == []  # no look-ahead when nothing is to be chosen


def test_omega_pid_by_hand_on_the_pair_only():
    # Kp 5, Kd 0.1, Ki 10, dt 0.01; the pair (2, 3) is limbs 3 and 4.  Candidate 3 scores highest but
    # is outside the actuator ranges; of the inside ones candidate 2, d = (-1, +1), is the best.
    ev = Evader(EvaderParams(kp=5.0, kd=0.1, ki=10.0), dt_s=DT)
    score = Scripted(inside=(True, True, True, False), omega=(0.5, 1.0, 2.0, 9.0))
    ev.update(3.0, (2, 3), ABOVE, score)  # e = -0.5: inactive, but it is the derivative's previous value
    # omega, then by hand: e = 1 - omega / 2, de = (e - e_prev) / dt, I += e dt, |f| = max(5 e + 0.1 de + 10 I, 0)
    ticks = [
        (1.8, 0.001, 0.5 + 6.0 + 0.01),  # e 0.10, de  60
        (1.6, 0.003, 1.0 + 1.0 + 0.03),  # e 0.20, de  10
        (1.5, 0.0055, 1.25 + 0.5 + 0.055),  # e 0.25, de   5
        (1.7, 0.007, 0.0),  # e 0.15, de -10: 0.75 - 1 + 0.07 < 0, clamped (module docstring)
        (1.7, 0.0085, 0.75 + 0.0 + 0.085),  # e 0.15, de   0
    ]
    for om, integral, mag in ticks:
        f = ev.update(om, (2, 3), ABOVE, score)
        assert ev.active
        np.testing.assert_allclose(ev.int_omega, [0.0, 0.0, integral, integral], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(f, [0.0, 0.0, -mag, mag], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(ev.int_det, np.zeros(4))  # det above its limit
        # the four candidates are the magnitude in the four directions of eq. 24
        np.testing.assert_allclose(score.asked[-1][:, 2:], DIRECTIONS * mag, atol=1e-12)
        np.testing.assert_array_equal(score.asked[-1][:, :2], np.zeros((4, 2)))
    assert ev.pair == (2, 3)


def test_outside_candidates_are_never_chosen_while_an_inside_one_exists():
    rng = np.random.default_rng(11)
    ev = Evader(dt_s=DT)
    for _ in range(300):
        inside = rng.random(4) < 0.5
        inside[rng.integers(4)] = True
        score = Scripted(inside, rng.random(4) * 5.0)
        f = ev.update(float(rng.uniform(0.0, 1.9)), (1, 2), ABOVE, score)
        k = int(np.flatnonzero((DIRECTIONS == ev.directions[1:3]).all(axis=1))[0])
        np.testing.assert_array_equal(f, score.asked[-1][k])
        assert inside[k]
        assert score.omega[k] == max(score.omega[inside])
    # none inside: the highest Omega is still taken
    ev = Evader(dt_s=DT)
    score = Scripted((False,) * 4, (1.0, 4.0, 2.0, 3.0))
    f = ev.update(1.0, (0, 3), ABOVE, score)
    assert f[0] > 0.0 and f[3] < 0.0


def test_det_index_adds_its_own_pid_and_both_sum():
    ev = Evader(dt_s=DT)
    f = ev.update(5.0, (2, 3), 0.012, Scripted())  # Omega above, det below: e_J = 0.2
    mag = 5.0 * 0.2 + 0.0 + 10.0 * 0.002
    np.testing.assert_allclose(f, [0.0, 0.0, mag, mag], rtol=1e-12)  # ties keep (+1, +1)
    np.testing.assert_allclose(ev.int_det, [0.0, 0.0, 0.002, 0.002], rtol=1e-12)
    np.testing.assert_array_equal(ev.int_omega, np.zeros(4))
    ev = Evader(dt_s=DT)
    f = ev.update(1.0, (2, 3), -0.012, Scripted())  # both: e_Omega = 0.5, e_J = 0.2
    mag = (2.5 + 10.0 * 0.005) + (1.0 + 10.0 * 0.002)
    np.testing.assert_allclose(f, [0.0, 0.0, mag, mag], rtol=1e-12)
    np.testing.assert_allclose(ev.int_omega, [0.0, 0.0, 0.005, 0.005], rtol=1e-12)


def test_exit_keeps_only_the_discharging_integral_action():
    ev = Evader(dt_s=DT)
    score = Scripted(omega=(0.0, 3.0, 1.0, 0.0))  # d = (+1, -1)
    for _ in range(30):
        ev.update(1.0, (2, 3), 0.012, score)
    i_om, i_det = ev.int_omega.copy(), ev.int_det.copy()
    seen = []
    for _ in range(200):
        f = ev.update(2.5, (2, 3), 0.03, score)  # e_Omega = -0.25, e_J = -1
        assert not ev.active
        i_om = np.maximum(i_om - 0.25 * 0.01, 0.0)
        i_det = np.maximum(i_det - 1.0 * 0.01, 0.0)
        np.testing.assert_allclose(ev.int_omega, i_om, atol=1e-15)
        np.testing.assert_allclose(ev.int_det, i_det, atol=1e-15)
        np.testing.assert_allclose(f, np.array([1.0, 1.0, 1.0, -1.0]) * 10.0 * (i_om + i_det), atol=1e-12)
        seen.append(abs(f[2]))
    assert np.all(np.diff(seen) <= 0.0) and seen[0] > 0.0 and seen[-1] == 0.0
    assert np.all(ev.int_omega >= 0.0) and np.all(ev.int_det >= 0.0)


_PAIRS_WITHOUT_LIMB_4 = [(0, 1), (0, 2), (1, 2)]
_tick = st.tuples(
    st.floats(0.0, 4.0), st.floats(-0.03, 0.03), st.sampled_from(_PAIRS_WITHOUT_LIMB_4), st.integers(0, 3)
)


@settings(database=None, derandomize=True, deadline=None, max_examples=150)
@given(st.lists(_tick, min_size=1, max_size=60))
def test_integrators_never_negative_and_idle_limbs_never_pushed(ticks):
    ev = Evader(dt_s=DT)
    for om, det, pair, pref in ticks:
        omega = np.zeros(4)
        omega[pref] = 1.0
        f = ev.update(om, pair, det, Scripted(omega=omega))
        assert np.all(ev.int_omega >= 0.0) and np.all(ev.int_det >= 0.0)
        assert f[3] == 0.0 and ev.int_omega[3] == 0.0 and ev.int_det[3] == 0.0
        assert np.all(f * ev.directions >= 0.0)  # magnitudes clamped >= 0: the sign is the direction
        if not ev.active:
            np.testing.assert_allclose(f, ev.directions * 10.0 * (ev.int_omega + ev.int_det), atol=1e-12)


def test_limb_leaving_the_pair_keeps_its_force_and_integrator():
    ev = Evader(dt_s=DT)
    score = Scripted(omega=(0.0, 3.0, 1.0, 0.0))
    for _ in range(20):
        f = ev.update(1.0, (2, 3), ABOVE, score)
    f_limb2, i_limb2 = f[2], ev.int_omega[2]
    assert f_limb2 > 0.0
    for _ in range(20):
        f = ev.update(0.8, (1, 3), ABOVE, score)  # still singular, limb 3 (index 2) no longer responsible
        assert f[2] == f_limb2 and ev.int_omega[2] == i_limb2
    assert ev.int_omega[1] == pytest.approx(20 * 0.6 * 0.01)  # the newcomer integrates from 0
    assert ev.int_omega[3] > ev.int_omega[2]  # the one that stayed kept integrating
    assert f[0] == 0.0


def test_alternating_preference_flips_directions_and_counts():
    ev = Evader(dt_s=DT)
    prefer = [Scripted(omega=(2.0, 0.0, 0.0, 1.0)), Scripted(omega=(1.0, 0.0, 0.0, 2.0))]
    dirs = []
    for k in range(6):
        ev.update(1.0, (2, 3), ABOVE, prefer[k % 2])
        dirs.append(tuple(ev.directions[2:]))
    assert dirs == [(1.0, 1.0), (-1.0, -1.0)] * 3
    assert ev.flips == 5
    ev.update(1.0, (0, 1), ABOVE, prefer[1])  # a new pair is not a flip
    assert ev.flips == 5


def test_ties_keep_the_directions_in_use():
    ev = Evader(dt_s=DT)
    ev.update(1.0, (2, 3), ABOVE, Scripted(omega=(0.0, 0.0, 0.0, 1.0)))  # now d = (-1, -1)
    for _ in range(5):  # every candidate equally good (as with a zero magnitude): no change, no flip
        f = ev.update(1.0, (2, 3), ABOVE, Scripted(omega=(1.0, 1.0, 1.0, 1.0)))
        assert tuple(ev.directions[2:]) == (-1.0, -1.0) and f[2] < 0.0 and f[3] < 0.0
    assert ev.flips == 0


@pytest.mark.parametrize(
    ("field", "value"),
    [("kp", -1.0), ("kd", math.nan), ("ki", math.inf), ("omega_lim_deg", 0.0), ("det_lim", -0.01)],
)
def test_evader_params_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        EvaderParams(**{field: value})


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan, math.inf])
def test_evader_refuses_a_period_that_is_not_positive(dt):
    with pytest.raises(ValueError, match="dt_s"):
        Evader(dt_s=dt)


def test_paper_t1_directions_are_plus_limb3_minus_limb4():
    """Sec. VII.C.1: at T1's near-singular pose the evader pushes limb 3 out and limb 4 in.

    The score is the paper's: apply the candidate to the joint DMP virtually (one period, as the
    controller does), predict the pose to first order y + J_D^-1 dq, evaluate Omega_min there.
    """
    ind = evaluate_pose(T1_END)
    assert ind.pair == (2, 3) and ind.omega_min_deg < 2.0
    dmp = DMP(design_msd(0.001, 0.2), 0.01).fit(np.tile(ind.q, (101, 1)))

    def score(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        y = T1_END + np.linalg.solve(ind.jd, (dmp.lookahead(c, 1) - ind.q).T).T
        return np.ones(4, dtype=bool), omega_min(omega_angles(y))[0]

    ev = Evader(dt_s=DT)
    for _ in range(5):
        f = ev.update(ind.omega_min_deg, ind.pair, ind.det_jd, score)
        assert f[2] > 0.0 and f[3] < 0.0 and f[0] == 0.0 and f[1] == 0.0
    assert tuple(ev.directions[2:]) == (1.0, -1.0)
    assert ev.flips == 0
