"""Rigid-body model and wrench maps: checked against energy and virtual power, not against themselves."""

from __future__ import annotations

import numpy as np
import pytest

from controlcore.dynamics import (
    GRAVITY_M_S2,
    BodyParams,
    gravity_force,
    mass_matrix,
    platform_wrench_to_pose,
    pose_to_platform_wrench,
    rotation,
)
from controlcore.kinematics import inverse_kinematics, jacobian
from controlcore.pdg import PDGController, PDGGains

DT = 0.01  # the control period [s]
RNG = np.random.default_rng(7)
POSES = np.column_stack(
    (RNG.uniform(-0.03, 0.08, 20), RNG.uniform(0.64, 0.76, 20), RNG.uniform(-0.05, 0.2, 20), RNG.uniform(-0.2, 0.3, 20))
)
BODY = BodyParams(mass_kg=9.0, com_m=(0.02, -0.01, 0.07), inertia_kg_m2=(0.2, 0.3, 0.1))


def com(y):
    return np.array([y[0], 0.0, y[1]]) + rotation(y[2], y[3]) @ np.array(BODY.com_m)


def omega(y, yd):
    n = rotation(y[2], y[3])[:, 2]
    return yd[2] * np.array([0.0, 1.0, 0.0]) + yd[3] * n


@pytest.mark.parametrize("y", POSES[:8])
def test_mass_matrix_gives_the_kinetic_energy(y):
    m = mass_matrix(y, BODY)
    assert np.allclose(m, m.T, atol=1e-14)
    assert np.linalg.eigvalsh(m).min() > 0.0
    for _ in range(5):
        yd = RNG.normal(size=4)
        h = 1e-6
        v_g = (com(y + h * yd) - com(y - h * yd)) / (2 * h)
        w = omega(y, yd)
        inertia = rotation(y[2], y[3]) @ np.diag(BODY.inertia_kg_m2) @ rotation(y[2], y[3]).T
        energy = 0.5 * BODY.mass_kg * v_g @ v_g + 0.5 * w @ inertia @ w
        assert 0.5 * yd @ m @ yd == pytest.approx(energy, rel=1e-8)


@pytest.mark.parametrize("y", POSES[:8])
def test_gravity_force_is_minus_the_potential_gradient(y):
    def potential(yy):
        return BODY.mass_kg * GRAVITY_M_S2 * com(yy)[2]

    h = 1e-6
    grad = np.array([(potential(y + h * e) - potential(y - h * e)) / (2 * h) for e in np.eye(4)])
    assert np.allclose(gravity_force(y, BODY), -grad, atol=1e-6)


@pytest.mark.parametrize("y", POSES[:8])
def test_wrench_maps_conserve_power(y):
    wrench_m = RNG.normal(size=6)
    yd = RNG.normal(size=4)
    rot = rotation(y[2], y[3])
    f, m = rot @ wrench_m[:3], rot @ wrench_m[3:]
    v_om = np.array([yd[0], 0.0, yd[1]])
    power = f @ v_om + m @ omega(y, yd)
    assert platform_wrench_to_pose(wrench_m, y) @ yd == pytest.approx(power, abs=1e-12)
    w = RNG.normal(size=4)
    assert np.allclose(platform_wrench_to_pose(pose_to_platform_wrench(w, y), y), w, atol=1e-12)


@pytest.mark.parametrize("y", POSES[:8])
def test_pdg_gravity_term_balances_gravity_through_the_actuators(y):
    pdg = PDGController(body=BODY, dt_s=DT)
    g = pdg.gravity_term(y)
    assert np.allclose(jacobian(y).T @ g, -gravity_force(y, BODY), atol=1e-9)


@pytest.mark.parametrize("y", POSES[:8])
def test_pdg_command_is_the_law_with_the_gravity_term(y):
    """The compiled PD+G against its numpy form: Kp e + Kd (qd_ref - dq / dt) + G, saturated."""
    gains = PDGGains(kp_n_per_m=(5e4, 4e4, 3e4, 2e4), kd_n_s_per_m=(1.5e3, 1e3, 500.0, 100.0), tau_max_n=1500.0)
    pdg = PDGController(gains, body=BODY, dt_s=DT)
    q = inverse_kinematics(y)
    q_prev, q_ref, qd_ref = q - RNG.normal(scale=1e-4, size=4), q + RNG.normal(scale=2e-3, size=4), RNG.normal(size=4)
    pdg.reset(q_prev)
    want = (
        np.array(gains.kp_n_per_m) * (q_ref - q)
        + np.array(gains.kd_n_s_per_m) * (qd_ref - (q - q_prev) / pdg.dt_s)
        + pdg.gravity_term(y)
    )
    got = pdg.command(q_ref.tolist(), qd_ref.tolist(), q.tolist(), y.tolist(), jacobian(y).tolist())
    np.testing.assert_allclose(got, np.clip(want, -1500.0, 1500.0), rtol=1e-12, atol=1e-9)
    pdg.reset(q_prev)
    np.testing.assert_allclose(pdg.command(q_ref, qd_ref, q, y), got, rtol=1e-12, atol=1e-9)  # J_D from y


def test_pdg_law_and_saturation():
    pdg = PDGController(
        PDGGains(kp_n_per_m=(1e4,) * 4, kd_n_s_per_m=(100.0,) * 4, tau_max_n=50.0), gravity=False, dt_s=DT
    )
    q = np.full(4, 0.7)
    pdg.reset(q)
    tau = pdg.command(q + [1e-3, -1e-3, 0.0, 0.0], np.zeros(4), q, [0.05, 0.73, 0.07, 0.0])
    assert tau == pytest.approx([10.0, -10.0, 0.0, 0.0])
    # moved 1 mm in one 10 ms period: 0.1 m/s of measured velocity, damped at 100 N·s/m
    tau = pdg.command(q, np.zeros(4), q + [1e-3, 0, 0, 0], [0.05, 0.73, 0.07, 0.0])
    assert tau == pytest.approx([-10.0 - 10.0, 0.0, 0.0, 0.0])
    tau = pdg.command(q + 1.0, np.zeros(4), q, [0.05, 0.73, 0.07, 0.0])
    assert np.all(tau == 50.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"mass_kg": -1.0}, "mass_kg"), ({"com_m": (0.0, 0.0)}, "com_m"), ({"inertia_kg_m2": (0.1, 0.0, 0.1)}, "inertia")],
)
def test_bad_body_params_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        BodyParams(**kwargs)


def test_bad_gains_name_the_field():
    with pytest.raises(ValueError, match="kp_n_per_m"):
        PDGGains(kp_n_per_m=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="tau_max_n"):
        PDGGains(tau_max_n=0.0)
    with pytest.raises(ValueError, match="dt_s"):
        PDGController(dt_s=0.0)
