"""The simulated robot under PD+G: gravity balance, holding a push, and the Type II runaway."""

from __future__ import annotations

import numpy as np
import pytest

from controlcore.dynamics import platform_wrench_to_pose
from controlcore.interfaces import Actuators, PoseSource, WrenchSource
from controlcore.kinematics import evaluate_pose, inverse_kinematics
from controlcore.pdg import PDGController
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec

T2 = np.array([0.0488, 0.7291, 0.0726, -0.0240])
T1_END = np.array([0.0166, 0.7076, 0.150447, 0.316777])
DT = 0.01


def psi_ramp(peak_nm: float, start_s: float = 0.5, ramp_s: float = 2.5) -> PatientSpec:
    return PatientSpec(script=((start_s, (0.0, 0.0, 0.0, 0.0)), (start_s + ramp_s, (0.0, 0.0, 0.0, peak_nm))))


def hold(y0: np.ndarray, patient: PatientSpec, seconds: float, gravity: bool = True, seed: int = 1):
    """Hold IK(y0) with PD+G; returns the true poses per tick, the commands, and whether it ran away."""
    sim = SimRobot(y0, patient, seed=seed)
    pdg = PDGController(gravity=gravity, dt_s=DT)
    q_ref = inverse_kinematics(y0)
    sim.enable()
    pdg.reset(sim.read_positions())
    poses, taus = [], []
    for _ in range(round(seconds / DT)):
        tau = pdg.command(q_ref, np.zeros(4), sim.read_positions(), sim.read_pose().y)
        taus.append(sim.command_force(tau))
        sim.advance(DT)
        y, _ = sim.ground_truth()
        poses.append(y)
        if abs(y[3] - y0[3]) > 0.3 or sim.fault() is not None:
            return np.array(poses), np.array(taus), True
    return np.array(poses), np.array(taus), False


def test_sim_robot_implements_the_control_core_interfaces():
    sim = SimRobot(T2)
    assert isinstance(sim, PoseSource)
    assert isinstance(sim, WrenchSource)
    assert isinstance(sim, Actuators)


def test_gravity_is_balanced_by_the_model_g_term_at_rest():
    poses, _, ran_away = hold(T2, PatientSpec(), 3.0)
    assert not ran_away
    dev = np.abs(poses - T2).max(axis=0)
    assert dev[:2].max() < 2e-5  # m
    assert dev[2:].max() < 1e-4  # rad
    # Without G the same gains let the platform sag visibly: the check above can fail.
    poses_no_g, _, _ = hold(T2, PatientSpec(), 3.0, gravity=False)
    assert np.abs(poses_no_g[-1] - T2)[3] > 5e-3


def test_pd_g_holds_20_nm_about_psi_at_the_t2_pose():
    poses, taus, ran_away = hold(T2, psi_ramp(20.0), 6.0)
    assert not ran_away
    dpsi = poses[-1, 3] - T2[3]
    assert 0.02 < dpsi < 0.1  # rad: yields in the push direction, a few degrees, and stays
    assert np.abs(poses[-100:, 3] - poses[-1, 3]).max() < 1e-3  # settled over the last second
    assert evaluate_pose(poses[-1]).omega_min_deg > 2.0
    assert np.abs(taus).max() < 1500.0  # never saturated


def test_the_same_push_makes_psi_run_away_at_the_t1_end_pose():
    poses, _, ran_away = hold(T1_END, psi_ramp(20.0), 6.0)
    assert ran_away
    # It went before the push reached its 20 N·m (at 3.0 s), through a near-singular pose.
    assert len(poses) * DT < 3.0
    assert min(evaluate_pose(y).omega_min_deg for y in poses[-20:]) < 0.5


def test_locked_actuators_cannot_bear_a_push_at_a_type_ii_singularity():
    from scipy.optimize import brentq

    from controlcore.kinematics import det_jd

    psi_s = brentq(lambda p: float(det_jd([0.05, 0.73, 0.07, p])), 0.4, 0.6)
    singular = np.array([0.05, 0.73, 0.07, psi_s])
    regular = np.array([0.05, 0.73, 0.07, 0.0])
    push = PatientSpec(script=((0.0, (0.0, 0.0, 0.0, 5.0)),))
    moved = {}
    for name, y0 in (("singular", singular), ("regular", regular)):
        sim = SimRobot(y0, push, seed=3)
        sim.brake()
        sim.advance(0.5)
        y, _ = sim.ground_truth()
        moved[name] = np.abs(y - y0)[2:].max()
    assert moved["regular"] < 5e-5
    assert moved["singular"] > 2e-3


def test_encoders_quantise_to_one_micrometre():
    sim = SimRobot(T2, seed=4)
    q = sim.read_positions()
    y, _ = sim.ground_truth()
    assert np.allclose(q / 1e-6, np.round(q / 1e-6), atol=1e-6)
    assert np.abs(q - inverse_kinematics(y)).max() <= 0.5e-6 + 1e-12


@pytest.mark.parametrize("step_s", [0.001, 0.002])  # read after each 1 ms (odd-ms periods) or 2 ms plant step
def test_motion_capture_samples_at_120_hz_with_noise(step_s):
    sim = SimRobot(T2, seed=5)
    sim.brake()
    stamps, ys = [], []
    for _ in range(round(0.1 / step_s)):
        sim.advance(step_s)
        s = sim.read_pose()
        if not stamps or s.t_s != stamps[-1]:
            stamps.append(s.t_s)
            ys.append(s.y)
    periods = np.diff(stamps)
    assert np.all((periods > 0.0075) & (periods < 0.0095))
    assert np.mean(periods) == pytest.approx(1 / 120, abs=4e-4)
    noise = np.array(ys) - T2
    assert 2e-5 < noise[:, 0].std() < 1e-4


def test_force_sensor_reads_the_patient_push_after_tare():
    sim = SimRobot(T2, psi_ramp(8.0, start_s=0.2, ramp_s=0.1), seed=6)
    raw = sim.read_wrench().wrench
    assert np.abs(raw).max() > 0.0  # bias before tare
    sim.tare()
    sim.brake()
    sim.advance(0.5)
    y, _ = sim.ground_truth()
    readings = np.array([platform_wrench_to_pose(sim.read_wrench().wrench, y) for _ in range(200)])
    mean = readings.mean(axis=0)
    assert mean[3] == pytest.approx(8.0, abs=0.01)
    assert np.abs(mean[:3]).max() < 0.05


def test_actuator_commands_saturate_and_brake_ignores_them():
    sim = SimRobot(T2)
    assert np.all(sim.command_force(np.full(4, 900.0)) == 0.0)  # not enabled yet
    sim.enable()
    applied = sim.command_force(np.array([5000.0, -5000.0, 10.0, -1600.0]))
    assert applied.tolist() == [1500.0, -1500.0, 10.0, -1500.0]
    with pytest.raises(ValueError, match="4 finite forces"):
        sim.command_force(np.array([np.nan, 0.0, 0.0, 0.0]))
    sim.brake()
    q0 = sim.read_positions()
    sim.advance(1.0)
    assert np.abs(sim.read_positions() - q0).max() <= 2e-6


def test_simulation_is_deterministic_for_a_seed():
    a, ta, _ = hold(T2, psi_ramp(5.0), 1.0, seed=11)
    b, tb, _ = hold(T2, psi_ramp(5.0), 1.0, seed=11)
    _, tc, _ = hold(T2, psi_ramp(5.0), 1.0, seed=12)
    assert np.array_equal(a, b) and np.array_equal(ta, tb)
    assert not np.array_equal(ta, tc)


def test_bad_advance_step_is_refused():
    sim = SimRobot(T2)
    with pytest.raises(ValueError, match="whole number"):
        sim.advance(0.0105)
    sim.advance(0.005)  # an odd number of milliseconds: 1 ms plant steps
    sim.advance(0.01)  # and back to 2 ms
    assert sim.time_s == pytest.approx(0.015, abs=1e-12)


def test_position_mode_servos_the_lengths_and_brake_cancels_it():
    sim = SimRobot(T2, seed=8)
    sim.enable()
    target = inverse_kinematics(T2) + np.array([0.002, -0.001, 0.0015, 0.0])
    assert np.allclose(sim.command_position(target), target)
    sim.advance(0.5)
    # a PD without gravity compensation: sags by load / Kp, about 90 N / 2e5 N/m on the central limb
    assert np.abs(sim.read_positions() - target).max() < 1e-3
    clipped = sim.command_position(np.full(4, 2.0))
    assert np.allclose(clipped, [0.9337, 0.9274, 0.9302, 0.829])  # never beyond the actuator ranges
    sim.brake()
    q0 = sim.read_positions()
    sim.advance(0.3)
    assert np.abs(sim.read_positions() - q0).max() <= 2e-6
