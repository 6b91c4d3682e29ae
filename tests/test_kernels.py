"""The compiled kernels (controlcore/_kernels.c) against their numpy reference, to rounding tolerances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from controlcore import _kernels
from controlcore import kinematics as kin
from controlcore.dmp import DMP, design_msd
from controlcore.dynamics import (
    BodyParams,
    gravity_force,
    mass_matrix,
    platform_wrench_to_pose,
    pose_to_platform_wrench,
)
from controlcore.force_profile import admittance_error
from drivers.sim.plant import Plant, PlantParams

G = kin.PAPER_GEOMETRY
RNG = np.random.default_rng(7)
# the workspace the exercises use, and a margin around it: (xm, zm) [m], (theta, psi) [rad]
POSES = np.column_stack(
    [
        RNG.uniform(-0.05, 0.12, 3000),
        RNG.uniform(0.55, 0.72, 3000),
        RNG.uniform(-0.6, 0.6, 3000),
        RNG.uniform(-0.6, 0.6, 3000),
    ]
)
BODY = BodyParams(mass_kg=9.0, com_m=(0.02, -0.01, 0.07), inertia_kg_m2=(0.2, 0.3, 0.1))


def test_ik_and_jd_match_the_array_formulation():
    want_q, want_jd = kin.inverse_kinematics(POSES), kin.jacobian(POSES)
    for y, q, jd in zip(POSES.tolist(), want_q, want_jd, strict=True):
        got_q, got_jd = _kernels.ik_jd(*y, G._scalars)
        assert_allclose(got_q, q, rtol=0, atol=1e-15)
        assert_allclose(got_jd, jd, rtol=0, atol=1e-14)


def test_indices_match_the_array_formulation():
    omega, det = kin.omega_angles(POSES), kin.det_jd(POSES)
    om_min, pair = kin.omega_min(omega)
    for k, y in enumerate(POSES.tolist()):
        ind = kin.evaluate_pose(y)
        assert ind.det_jd == pytest.approx(det[k], rel=1e-12, abs=1e-15)
        assert_allclose(ind.omega_deg, omega[k], rtol=0, atol=1e-9)
        assert ind.omega_min_deg == pytest.approx(om_min[k], abs=1e-9)
        if np.partition(omega[k], 1)[1] - om_min[k] > 1e-9:  # a clear minimum: the same pair
            assert ind.pair == tuple(pair[k].tolist())


def test_a_singular_pose_gives_zero_omega_and_det():
    from scipy.optimize import brentq

    from tests.test_kinematics import t2_psi

    psi = brentq(lambda p: float(kin.det_jd(t2_psi(p))), 0.45, 0.55, xtol=1e-15)
    ind = kin.evaluate_pose(t2_psi(psi))
    assert abs(ind.det_jd) < 1e-12 and ind.omega_min_deg < 1e-3


def test_det_matches_numpy():
    for y in POSES[:200].tolist():
        _, jd = _kernels.ik_jd(*y, G._scalars)
        assert _kernels.det(jd) == pytest.approx(float(np.linalg.det(jd)), rel=1e-9, abs=1e-15)


def test_forward_kinematics_round_trip():
    for y in POSES[::30].tolist():
        q, _ = _kernels.ik_jd(*y, G._scalars)
        guess = np.array(y) + 2e-3
        res = kin.forward_kinematics(q, guess)
        assert_allclose(res.y, y, atol=1e-10)
        assert 1 <= res.iterations <= 8
        assert math.copysign(1.0, res.det_jd) == math.copysign(1.0, float(kin.det_jd(guess)))


def test_lookahead_is_the_dmp_lookahead_and_the_first_order_pose():
    """The evader's compiled look-ahead against DMP.lookahead, numpy's solve and omega_angles."""
    y = np.array([0.0166, 0.7076, 0.150447, 0.316777])  # T1's end, near the singularity
    q, jd = kin.inverse_kinematics(y), kin.jacobian(y)
    dmp = DMP(design_msd(0.001, 0.2), 0.01).fit(np.linspace(q, q + [0.01, -0.01, 0.02, 0.0], 101))
    for _ in range(10):
        dmp.step([5.0, -3.0, 1.0, 0.0])
    f_adm = np.array([0.5, -0.2, 0.1, 0.3])
    cands = RNG.normal(scale=10.0, size=(4, 4))
    lo, hi = np.array(G.q_min), np.array(G.q_max)
    lo[2] = dmp.lookahead(f_adm + cands[1], 2)[2] + 1e-6  # candidate 1 just below limb 3's range
    inside, omega = _kernels.lookahead(
        cands.tolist(), dmp.free_response(2), dmp.coupling_gain(2), f_adm.tolist(), lo.tolist(), hi.tolist(),
        q.tolist(), y.tolist(), jd.tolist(), G._scalars,
    )  # fmt: skip
    q_next = dmp.lookahead(f_adm + cands, 2)
    poses = y + np.linalg.solve(jd, (q_next - q).T).T
    assert inside == np.all((q_next >= lo) & (q_next <= hi), axis=1).tolist() == [True, False, True, True]
    assert_allclose(omega, kin.omega_min(kin.omega_angles(poses))[0], rtol=0, atol=1e-9)
    with pytest.raises(ZeroDivisionError):
        _kernels.lookahead(cands.tolist(), *([0.0] * 4,) * 7, [[0.0] * 4] * 4, G._scalars)


@pytest.mark.parametrize("y", POSES[:20])
def test_wrench_maps_and_body_terms_match_the_array_functions(y):
    w6, w4, f_ref = RNG.normal(scale=20.0, size=6), RNG.normal(scale=20.0, size=4), RNG.normal(size=4)
    f_meas, e_f = _kernels.force_error(f_ref.tolist(), w6.tolist(), y[2], y[3])
    assert_allclose(f_meas, -platform_wrench_to_pose(w6, y), rtol=1e-13, atol=1e-12)
    assert_allclose(e_f, admittance_error(f_ref, -platform_wrench_to_pose(w6, y)), rtol=1e-13, atol=1e-12)  # eq. 14
    assert_allclose(_kernels.pose_to_wrench(w4.tolist(), y[2], y[3]), pose_to_platform_wrench(w4, y), atol=1e-12)
    m_y, w_g = _kernels.body_terms(y[2], y[3], BODY._scalars)
    assert_allclose(np.reshape(m_y, (4, 4)), mass_matrix(y, BODY), rtol=1e-13, atol=1e-14)
    assert_allclose(w_g, gravity_force(y, BODY), rtol=1e-13, atol=1e-12)


def _reference_step(plant: Plant, tau: np.ndarray, w_ext: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """drivers/sim/plant.py's implicit Euler step written in numpy from its docstring and PlantParams."""
    p, h = plant.p, plant.step_s
    y, v = plant.y, plant.yd
    q, jd = kin.inverse_kinematics(y), kin.jacobian(y)
    w = np.full(4, p.actuator_inertia_kg + h * p.actuator_friction_n_s_per_m)
    f = tau.copy()
    if plant.braked:
        w += h * p.brake_damping_n_s_per_m + h * h * p.brake_stiffness_n_per_m
        f = -p.brake_stiffness_n_per_m * (q - np.array(plant._q_lock))
    lo, hi = np.array(p.geom.q_min) - p.end_stop_margin_m, np.array(p.geom.q_max) + p.end_stop_margin_m
    over = np.where(q > hi, q - hi, np.where(q < lo, q - lo, 0.0))
    w += np.where(over != 0.0, h * p.end_stop_damping_n_s_per_m + h * h * p.end_stop_stiffness_n_per_m, 0.0)
    f -= p.end_stop_stiffness_n_per_m * over
    m_y = mass_matrix(y, p.body)
    lhs = m_y + h * np.diag(p.platform_damping) + jd.T @ np.diag(w) @ jd
    rhs = m_y @ v + jd.T @ (p.actuator_inertia_kg * jd @ v + h * f) + h * (w_ext + gravity_force(y, p.body))
    v_new = np.linalg.solve(lhs, rhs)
    return y + h * v_new, v_new


@pytest.mark.parametrize("case", ["free", "braked", "end stop"])
def test_plant_step_is_the_implicit_euler_step_in_numpy(case):
    y0 = np.array([0.0488, 0.7291, 0.0726, -0.024]) if case != "end stop" else np.array([0.0, 0.93, 0.0, 0.0])
    plant = Plant(PlantParams(body=BODY, body_update_steps=1), y0)
    plant.set_brake(case == "braked")
    plant._v = [0.01, -0.02, 0.05, 0.1]
    if case == "braked":
        plant._q_lock = (kin.inverse_kinematics(y0) - 1e-4).tolist()
    tau, w_ext = RNG.normal(scale=200.0, size=4), RNG.normal(scale=5.0, size=4)
    want_y, want_v = _reference_step(plant, tau, w_ext)
    plant.step(tau.tolist(), w_ext.tolist())
    assert_allclose(plant.yd, want_v, rtol=1e-9, atol=1e-12)
    assert_allclose(plant.y, want_y, rtol=0, atol=1e-14)
    assert any(plant.end_stop) == (case == "end stop")


V4 = [0.0] * 4
JD0 = [V4] * 4
E = (0.5, 0.0)  # (e_Omega, e_J) of an active evader


@pytest.mark.parametrize(
    "call, error",
    [
        (lambda: _kernels.ik_jd(0.0, 0.6, 0.0, 0.0), TypeError),
        (lambda: _kernels.ik_jd(0.0, 0.6, 0.0, 0.0, (1.0,) * 10), TypeError),
        (lambda: _kernels.ik_jd("x", 0.6, 0.0, 0.0, G._scalars), TypeError),
        (lambda: _kernels.det([[1.0] * 4] * 3), ValueError),
        (lambda: _kernels.matvec4([[1.0] * 4] * 4, [1.0] * 3), ValueError),
        (lambda: _kernels.msd_step((), [0.0], [0.0], [0.0]), TypeError),
        (lambda: _kernels.msd_step(([0.0],) * 6, [0.0] * 17, [0.0], [0.0]), ValueError),
        (lambda: _kernels.force_error(V4, [0.0] * 5, 0.0, 0.0), ValueError),
        (lambda: _kernels.body_terms(0.0, 0.0, (1.0,) * 6), TypeError),
        (lambda: _kernels.pdg(V4, V4, V4, V4, (1.0,) * 10, JD0, 0.0, 0.0, BODY._scalars), ZeroDivisionError),
        (lambda: _kernels.evader_step(V4, V4, V4, V4, E, E, (1, 1), (1.0,) * 4, None), ValueError),
        (lambda: _kernels.evader_step(V4, V4, V4, V4, E, E, (0, 1), (1.0,) * 4, lambda c: 3), ValueError),
        (lambda: _kernels.lookahead(3.0, V4, V4, V4, V4, V4, V4, V4, [[1.0] * 4] * 4, G._scalars), TypeError),
        (lambda: _kernels.plant_step(V4, V4, V4, JD0, V4, V4, [0.0] * 16, V4, None, (0.0,) * 19), ValueError),
    ],
)
def test_bad_arguments_raise_instead_of_crashing(call, error):
    with pytest.raises(error):
        call()
