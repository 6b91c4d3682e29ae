"""The approach planner: a minimum-jerk path to the exercise's first pose, checked before use."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controlcore.approach import ApproachLimits, plan_approach
from controlcore.evader import EvaderParams
from controlcore.kinematics import evaluate_pose, inverse_kinematics, jacobian

T1_START = np.array([0.038310, 0.640040, 0.114319, 0.063530])  # the lab's start pose, first row of T1
T1_END = np.array([0.0166, 0.7076, 0.150447, 0.316777])  # near the singularity: Omega_min < 2 deg
T2 = np.array([0.0488, 0.7291, 0.0726, -0.0240])
DT = 0.01


def test_the_path_runs_from_the_measured_pose_to_the_first_pose_at_dt():
    y0 = T1_START + [0.02, 0.03, 0.05, -0.04]
    path = plan_approach(y0, T1_START, DT)
    np.testing.assert_array_equal(path.poses[0], y0)
    np.testing.assert_array_equal(path.poses[-1], T1_START)
    np.testing.assert_allclose(np.diff(path.t_s), DT, rtol=1e-12)
    np.testing.assert_allclose(path.lengths, inverse_kinematics(path.poses), rtol=0, atol=1e-15)
    np.testing.assert_allclose(path.length_rates[50], jacobian(path.poses[50]) @ path.rates[50], rtol=1e-12)
    # the lengths' rates are the lengths' derivative (central differences, to the sampling's O(dt^2))
    np.testing.assert_allclose(path.length_rates[1:-1], np.gradient(path.lengths, DT, axis=0)[1:-1], atol=5e-6)
    assert path.omega_min_deg == pytest.approx(min(evaluate_pose(p).omega_min_deg for p in path.poses), abs=1e-9)


@pytest.mark.parametrize(
    "delta",
    [
        (0.05, 0.0, 0.0, 0.0),  # xm dominates: 20 mm/s
        (0.0, -0.08, 0.02, 0.0),  # zm
        (0.004, 0.002, 0.0, math.radians(20.0)),  # psi dominates: 5 deg/s
        (0.0, 0.0, math.radians(12.0), math.radians(3.0)),  # theta
    ],
)
def test_peak_speed_is_the_limit_on_the_dominant_coordinate_and_within_it_on_all(delta):
    y1 = T2
    y0 = T2 - np.array(delta)
    path = plan_approach(y0, y1, DT)
    limits = ApproachLimits().speeds
    peak = path.peak_speed
    assert np.all(peak <= limits * (1.0 + 1e-12))
    # the duration is rounded up to whole periods only: the dominant coordinate reaches its limit within one
    # period's worth (the 1 s minimum is shorter than these moves)
    dominant = int(np.argmax(np.abs(delta) / limits))
    assert peak[dominant] >= limits[dominant] * (1.0 - 2.0 * DT / path.duration_s)
    # the samples move no faster either (finite differences)
    assert np.all(np.abs(np.diff(path.poses, axis=0)).max(axis=0) / DT <= limits * (1.0 + 1e-9))


def test_velocity_and_acceleration_are_zero_at_both_ends():
    delta = np.array([0.03, 0.04, 0.1, 0.2])
    path = plan_approach(T2 - delta, T2, DT)
    np.testing.assert_array_equal(path.rates[0], np.zeros(4))
    np.testing.assert_allclose(path.rates[-1], np.zeros(4), atol=1e-18)
    # zero acceleration at an end: the speed grows as t^2 there (t with a nonzero acceleration), so two
    # periods from the end it is four times what it is one period from it
    for near, next_ in ((path.rates[1], path.rates[2]), (path.rates[-2], path.rates[-3])):
        np.testing.assert_allclose(next_ / near, 4.0, rtol=0.01)
    # and the jerk stays within the quintic's 60 |delta| / T^3
    jerk = np.abs(np.diff(path.rates, n=2, axis=0) / DT**2).max(axis=0)
    assert np.all(jerk <= 60.0 * delta / path.duration_s**3 * 1.01)


def test_a_short_move_takes_the_minimum_duration_and_no_move_is_one_sample():
    path = plan_approach(T2 - [0.001, 0.0, 0.0, 0.0], T2, DT)
    assert path.duration_s == pytest.approx(1.0)  # 1 mm at 20 mm/s would take 0.09 s
    assert len(plan_approach(T2, T2, DT, ApproachLimits(min_duration_s=0.0)).t_s) == 2


LOW_DET = EvaderParams(omega_lim_deg=0.1, det_lim=0.05)  # |det J_D| is about 0.03 near T1's start


@pytest.mark.parametrize(
    ("y0", "y1", "limits", "thresholds", "message"),
    [
        (T2 - [0.1, 0.12, 0.0, 0.0], T2, None, None, r"156 mm in \(xm, zm\), beyond the 150 mm bound"),
        (T2 - [0.0, 0.0, 0.0, math.radians(31.0)], T2, None, None, r"turns psi by 31.0 deg, beyond the 30.0 deg"),
        (T2 + [0.0, 0.14, 0.0, 0.0], T2, None, None, r"limits at t = 0.00 s: q42 = 0\.\d+ m is above its maximum"),
        (T1_END, T2, None, None, r"passes Omega_min \d\.\d\d deg at t = 0.00 s, below the 2 deg threshold"),
        (T1_START, T1_START + [0.0, 0.01, 0.0, 0.0], None, LOW_DET, r"passes \|det J_D\| 0\.0\d+ .* below the 0.05"),
        (T2 - [0.0, 0.0, 0.0, 0.2], T2, ApproachLimits(max_angle_rad=0.1), None, r"psi by 11.5 deg, beyond the 5.7"),
        ([0.0, math.nan, 0.0, 0.0], T2, None, None, r"measured pose is not a pose of the robot"),
        (T2, [0.0, 0.7, 0.0, 1.6], None, None, r"first pose is not a pose of the robot"),
    ],
)
def test_refusals_name_the_check_and_the_figure(y0, y1, limits, thresholds, message):
    with pytest.raises(ValueError, match=message):
        plan_approach(y0, y1, DT, limits, thresholds)


def test_a_path_through_the_singular_region_is_refused_where_it_dips():
    # from T2 along psi towards det J_D = 0 near psi 0.49 rad and back is refused on the way out
    y1 = T2 + [0.0, 0.0, 0.0, math.radians(29.0)]
    with pytest.raises(ValueError, match=r"passes Omega_min \d\.\d\d deg at t = [1-9]\d*\.\d\d s"):
        plan_approach(T2, y1, DT)


def test_bad_limits_and_period_are_refused():
    with pytest.raises(ValueError, match="speed_m_s"):
        ApproachLimits(speed_m_s=0.0)
    with pytest.raises(ValueError, match="dt_s"):
        plan_approach(T2, T2, 0.0)
