"""The combined controller (paper sec. VI, Fig. 3): configuration, open-loop runs, and the simulated robot."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from controlcore.controller import Controller, ControllerConfig, Measurement
from controlcore.dynamics import pose_to_platform_wrench
from controlcore.kinematics import forward_kinematics, inverse_kinematics, jacobian
from controlcore.pdg import PDGGains
from controlcore.tables import lab_table
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec

DT = 0.01
T1_END = np.array([0.0166, 0.7076, 0.150447, 0.316777])
U_2PCT = brentq(lambda u: (1.0 + u) * math.exp(-u) - 0.02, 1.0, 20.0)


@pytest.fixture(scope="module")
def t1() -> np.ndarray:
    return lab_table("T1")


@pytest.fixture(scope="module")
def t2() -> np.ndarray:
    return lab_table("T2")


def open_loop(profile: np.ndarray, config: ControllerConfig, measure_fk: bool):
    """Perfect measurements: q = the previous q_ref, y = FK(q) (or the demo row), no wrench."""
    c = Controller(profile, config=config)
    q = inverse_kinematics(profile[0])
    y = profile[0].copy()
    c.start(q)
    outs = []
    for k in range(len(profile) - 1):
        out = c.tick(Measurement(q=q, y=y, wrench=np.zeros(6)))
        outs.append(out)
        q = out.q_ref.copy()
        y = forward_kinematics(q, y).y if measure_fk else profile[k + 1]
    return c, outs


@pytest.fixture(scope="module")
def t1_no_evader(t1):
    return open_loop(t1, ControllerConfig(evader_enabled=False), measure_fk=False)


# -- configuration --------------------------------------------------------------------------------------


def test_defaults_are_the_papers():
    cfg = ControllerConfig()
    assert cfg.dt_s == 0.01
    assert (cfg.settling_eva_s, cfg.gain_eva_m_per_n) == (0.2, 0.001)
    ev = cfg.evader
    assert (ev.kp, ev.kd, ev.ki, ev.omega_lim_deg, ev.det_lim) == (5.0, 0.1, 10.0, 2.0, 0.015)
    assert cfg.gain_adm == (0.004, 0.002, 0.04, 0.04)
    assert cfg.settling_adm_s == (4.0, 2.0, 4.0, 4.0)
    assert cfg.evader_enabled and cfg.admittance_enabled and cfg.sing_pin_enabled


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("dt_s", 0.0),
        ("dt_s", math.nan),
        ("settling_eva_s", 0.015),
        ("settling_eva_s", math.inf),
        ("gain_eva_m_per_n", -0.001),
        ("design_rule", "fast"),
        ("lookahead_steps", 0),
        ("gain_adm", (0.004, 0.002, 0.04)),
        ("gain_adm", (0.004, 0.0, 0.04, 0.04)),
        ("settling_adm_s", (4.0, 0.1, 4.0, 4.0)),
        ("settling_adm_s", (4.0, math.nan, 4.0, 4.0)),
        ("settling_adm_s", (math.inf, 2.0, 4.0, 4.0)),
    ],
)
def test_bad_values_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ControllerConfig.build(**{field: value})


def test_dt_is_declared_once_and_passed_to_pdg_and_evader(t1):
    cfg = ControllerConfig.build(dt_s=0.005, evader={"kp": 2.0}, pdg=PDGGains(tau_max_n=900.0))
    assert cfg.evader.kp == 2.0 and cfg.pdg.tau_max_n == 900.0
    c = Controller(t1[:10], config=cfg)
    assert c.dmp.dt_s == c.pdg.dt_s == c.evader.dt_s == 0.005
    assert c.evader._gains[3] == 0.005 and c.pdg._gains[8] == 0.005  # what the compiled kernels divide by
    for name in ("pdg", "evader"):
        with pytest.raises(ValueError, match=rf"{name}\.dt_s is not a setting"):
            ControllerConfig.build(**{name: {"dt_s": 0.02}})
    with pytest.raises(ValueError, match="unknown evader setting 'gain'"):
        ControllerConfig.build(evader={"gain": 1.0})
    with pytest.raises(ValueError, match="pdg must be a PDGGains"):
        ControllerConfig.build(pdg=None)


# -- open loop on T1 with perfect measurements -------------------------------------------------------------


def test_t1_open_loop_tracks_the_joint_demo_without_the_evader(t1, t1_no_evader):
    c, outs = t1_no_evader
    q_demo = inverse_kinematics(t1)
    q_ref = np.array([o.q_ref for o in outs])
    err = q_ref - q_demo[1:]
    assert np.abs(err).max() < 3e-3  # a few mm: the DMP's fit
    assert np.all(np.sqrt(np.mean(err**2, axis=0)) < 1e-3)
    tau = np.array([o.tau for o in outs])
    assert np.all(np.isfinite(tau)) and np.abs(tau).max() <= 1500.0
    assert not any(o.evader_active for o in outs)
    assert all(np.all(o.f_eva == 0.0) and np.all(o.f_h == 0.0) for o in outs)
    assert c.finished and outs[-1].progress == 1.0
    # and the demo does reach below Omega_lim: that is what the evader run below is about
    assert min(o.indices.omega_min_deg for o in outs) < 0.5


def test_t1_open_loop_evader_pushes_limb3_out_and_limb4_in(t1, t1_no_evader):
    """Sec. VII.C.1 and Figs. 7-9: active from about 15 s, limbs 3 and 4, d = [+1, -1], Delta q of mm."""
    _, base = t1_no_evader
    _, outs = open_loop(t1, ControllerConfig(), measure_fk=True)
    active = np.array([o.evader_active for o in outs])
    first = int(np.flatnonzero(active)[0]) * DT
    assert 13.5 < first < 16.0
    f_eva = np.array([o.f_eva for o in outs])
    np.testing.assert_array_equal(f_eva[:, :2], 0.0)
    pushing = np.abs(f_eva[:, 2:]).max(axis=1) > 0.0
    assert np.all(f_eva[pushing, 2] > 0.0) and np.all(f_eva[pushing, 3] < 0.0)
    assert {o.indices.pair for o in np.array(outs)[active]} == {(2, 3)}
    dq = np.array([o.q_ref for o in outs]) - np.array([o.q_ref for o in base])
    np.testing.assert_allclose(dq[:, :2], 0.0, atol=1e-12)  # limbs 1, 2 untouched
    assert 2e-3 < dq[:, 2].max() < 1e-2 and -1e-2 < dq[:, 3].min() < -2e-3
    assert min(o.indices.omega_min_deg for o in outs) > 1.0  # kept near Omega_lim (the demo goes to 0.14)
    np.testing.assert_allclose(dq[-1], 0.0, atol=1e-4)  # integrators discharged, back on the demo


# -- the simulated robot, T2 --------------------------------------------------------------------------


def run_sim_t2(t2: np.ndarray, admittance: bool, seconds: float = 8.0) -> np.ndarray:
    rows = round(seconds / DT)
    c = Controller(t2[:rows], config=ControllerConfig(admittance_enabled=admittance))
    sim = SimRobot(t2[0], PatientSpec.psi_push(20.0, 2.0, 10.0), seed=3)
    sim.tare()
    sim.enable()
    c.start(sim.read_positions())
    poses = []
    for _ in range(rows):
        out = c.tick(Measurement(sim.read_positions(), sim.read_pose().y, sim.read_wrench().wrench))
        sim.command_force(out.tau)
        sim.advance(DT)
        poses.append(sim.ground_truth()[0])
    return np.array(poses)


def test_t2_admittance_yields_to_the_psi_push_and_pd_alone_barely_does(t2):
    y0 = t2[0]
    on = run_sim_t2(t2, admittance=True)
    off = run_sim_t2(t2, admittance=False)
    torque = 20.0 * (8.0 - 2.0) / 10.0  # N·m at the end of the run
    # PD+G alone: the static compliance (J_D^T Kp J_D + K_leg)^-1 of the joint servo
    jd = jacobian(y0)
    k_y = jd.T @ (np.diag(PDGGains().kp_n_per_m) @ jd) + np.diag(PatientSpec.psi_push().stiffness)
    pd_only = np.linalg.solve(k_y, [0.0, 0.0, 0.0, torque])[3]
    d_on, d_off = on[-1, 3] - y0[3], off[-1, 3] - y0[3]
    assert d_off == pytest.approx(pd_only, rel=0.3)
    assert d_on > 0.1  # rad, in the direction of the push
    assert d_on > 3.0 * d_off
    assert np.all(np.diff(on[150:, 3]) > -1e-3)  # keeps yielding, no sudden pull-back
    assert np.abs(on[:190, 3] - y0[3]).max() < 5e-3  # nothing before the push starts at 2 s


# -- sing_pin in the controller --------------------------------------------------------------------------


def test_sing_pin_zeroes_the_filter_input_so_f_h_decays_smoothly(t2):
    w_push = np.array([0.0, 0.0, 0.0, 2.0])  # N·m about psi, what the patient does
    results = {}
    for pin in (True, False):
        c = Controller(t2[:2001], config=ControllerConfig(sing_pin_enabled=pin))
        q = inverse_kinematics(t2[0])
        c.start(q)
        outs = []
        for k in range(1500):
            y = t2[0] if k < 1000 else T1_END  # the measured pose goes singular at tick 1000
            out = c.tick(Measurement(q=q, y=y, wrench=pose_to_platform_wrench(w_push, y)))
            outs.append(out)
            q = out.q_ref.copy()
        results[pin] = outs
    outs = results[True]
    assert not any(o.sing_pin for o in outs[:1000]) and all(o.sing_pin for o in outs[1000:])
    f0 = outs[999].f_h.copy()
    assert f0[3] == pytest.approx(2.0 * 0.04 / 0.001, rel=1e-3)  # e_F = -F_meas = +2 through H(0) = 40
    f = np.array([o.f_h[3] for o in outs[1000:]])
    t = np.arange(1, 501) * DT
    w = U_2PCT / 4.0
    np.testing.assert_allclose(f / f0[3], (1.0 + w * t) * np.exp(-w * t), rtol=0, atol=1e-3)
    assert abs(f[0] - f0[3]) < 1e-3 * abs(f0[3])  # no step at the switching tick
    assert np.all(np.diff(f) <= 0.0) and f.min() > 0.0
    # without the pin the filter keeps its input: F_H stays put although the pose is singular
    kept = np.array([o.f_h[3] for o in results[False][1000:]])
    assert kept.min() > 0.99 * f0[3]
