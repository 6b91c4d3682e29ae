"""The compiled kinematics kernels (controlcore/_kernels.c) against the array formulation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from controlcore import _kernels
from controlcore import kinematics as kin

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
        # the look-ahead's Omega_min without the normalisation: the same angle
        assert _kernels.omega_min(*y, G._scalars) == pytest.approx(om_min[k], abs=1e-9)
    assert _kernels.omega_min_many(POSES[:50].tolist(), G._scalars) == [
        _kernels.omega_min(*y, G._scalars) for y in POSES[:50].tolist()
    ]


def test_a_singular_pose_gives_zero_omega_and_det():
    from scipy.optimize import brentq

    from tests.test_kinematics import t2_psi

    psi = brentq(lambda p: float(kin.det_jd(t2_psi(p))), 0.45, 0.55, xtol=1e-15)
    ind = kin.evaluate_pose(t2_psi(psi))
    assert abs(ind.det_jd) < 1e-12 and ind.omega_min_deg < 1e-3
    assert kin.omega_min_at(t2_psi(psi)) < 1e-3
    assert kin.omega_min_at(t2_psi(0.0)) == pytest.approx(kin.evaluate_pose(t2_psi(0.0)).omega_min_deg, abs=1e-9)


def test_det_and_solve4():
    for y in POSES[:200].tolist():
        _, jd = _kernels.ik_jd(*y, G._scalars)
        assert _kernels.det(jd) == pytest.approx(float(np.linalg.det(jd)), rel=1e-9, abs=1e-15)
        r = RNG.normal(size=4)
        assert_allclose(_kernels.solve4_many(jd, [r.tolist()])[0], np.linalg.solve(jd, r), rtol=1e-9, atol=1e-12)
    with pytest.raises(ZeroDivisionError):
        rank_3 = [[1.0, 2.0, 0.0, 0.0], [2.0, 4.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1]]
        _kernels.solve4_many(rank_3, [[1, 0, 0, 0]])


def test_forward_kinematics_round_trip():
    for y in POSES[::30].tolist():
        q, _ = _kernels.ik_jd(*y, G._scalars)
        guess = np.array(y) + 2e-3
        res = kin.forward_kinematics(q, guess)
        assert_allclose(res.y, y, atol=1e-10)
        assert 1 <= res.iterations <= 8
        assert math.copysign(1.0, res.det_jd) == math.copysign(1.0, float(kin.det_jd(guess)))


@pytest.mark.parametrize(
    "call, error",
    [
        (lambda: _kernels.ik_jd(0.0, 0.6, 0.0, 0.0), TypeError),
        (lambda: _kernels.ik_jd(0.0, 0.6, 0.0, 0.0, (1.0,) * 10), TypeError),
        (lambda: _kernels.ik_jd("x", 0.6, 0.0, 0.0, G._scalars), TypeError),
        (lambda: _kernels.omega_min_many([[0.0, 0.6, 0.0]], G._scalars), ValueError),
        (lambda: _kernels.omega_min_many(3.0, G._scalars), TypeError),
        (lambda: _kernels.det([[1.0] * 4] * 3), ValueError),
        (lambda: _kernels.solve4_many([[1.0] * 4] * 4, [[1.0] * 3]), ValueError),
    ],
)
def test_bad_arguments_raise_instead_of_crashing(call, error):
    with pytest.raises(error):
        call()
