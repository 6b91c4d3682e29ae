"""Admittance filters H_lambda in series with the joint DMP (paper sec. VI, eqs. 26-29, Appendix B)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from controlcore import _kernels
from controlcore.admittance import Admittance, admittance_design, coupling
from controlcore.dmp import DMP, design_msd
from controlcore.kinematics import inverse_kinematics, jacobian

G_ADM = np.array([0.004, 0.002, 0.04, 0.04])  # m/N, m/N, rad/(N·m), rad/(N·m)  (sec. VII.B)
TS_ADM = np.array([4.0, 2.0, 4.0, 4.0])  # s
G_DMP = 0.001  # m/N
DT = 0.01
T2_POSE = np.array([0.0488, 0.7291, 0.0726, -0.024])
U_2PCT = brentq(lambda u: (1.0 + u) * math.exp(-u) - 0.02, 1.0, 20.0)


def paper_filter() -> Admittance:
    return Admittance(admittance_design(G_ADM, TS_ADM, G_DMP), DT)


def crossing_time(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """Time (interpolated) after which y stays beyond ``level`` (rising) - the 2 % band's lower edge."""
    k = int(np.flatnonzero(y < level)[-1])
    return float(t[k] + (level - y[k]) / (y[k + 1] - y[k]) * (t[k + 1] - t[k]))


def test_static_gain_of_h_is_g_adm_over_g_dmp_not_its_inverse():
    d = admittance_design(G_ADM, TS_ADM, G_DMP)
    np.testing.assert_allclose(1.0 / d.k, G_ADM / G_DMP, rtol=1e-12)  # [4, 2, 40, 40]
    np.testing.assert_allclose(d.d**2, 4.0 * d.k * d.m, rtol=1e-12)
    # eq. 29 read literally (K_H = G_adm / G_DMP as a stiffness) would give the inverse gain
    assert not np.allclose(1.0 / d.k, G_DMP / G_ADM)


def test_filter_step_settles_at_its_own_ts_per_dof_without_overshoot():
    adm = paper_filter()
    n = 1200
    f = np.array([adm.step(np.ones(4), False).copy() for _ in range(n)])
    t = np.arange(1, n + 1) * DT
    gain = G_ADM / G_DMP
    for j in range(4):
        y = f[:, j] / gain[j]
        assert crossing_time(t, y, 0.98) == pytest.approx(TS_ADM[j], rel=0.02)
        assert y.max() <= 1.0 + 1e-9
        assert np.all(np.diff(y) >= 0.0)
        # and sample by sample the critically damped closed form, omega_n from the 2 % rule
        w = U_2PCT / TS_ADM[j]
        np.testing.assert_allclose(y, 1.0 - (1.0 + w * t) * np.exp(-w * t), rtol=0, atol=1e-4)
    np.testing.assert_allclose(f[-1], gain, rtol=1e-3)


def test_admittance_design_rejects_bad_gains():
    with pytest.raises(ValueError, match="gain_adm"):
        admittance_design([0.004, -0.002, 0.04, 0.04], TS_ADM, G_DMP)
    with pytest.raises(ValueError, match="gain_dmp"):
        admittance_design(G_ADM, TS_ADM, 0.0)
    with pytest.raises(ValueError):
        admittance_design(G_ADM, [4.0, 0.0, 4.0, 4.0], G_DMP)


@pytest.mark.parametrize("dof", [0, 1, 2, 3])
def test_overall_chain_gain_is_g_adm_in_pose_coordinates(dof):
    """H, J_D and the joint DMP in series: the settled pose deviation per unit e_F is G_adm (eq. 48)."""
    jd = jacobian(T2_POSE)
    q0 = inverse_kinematics(T2_POSE)
    dmp = DMP(design_msd(G_DMP, 0.2), DT).fit(np.tile(q0, (3001, 1)))
    adm = paper_filter()
    e_f = np.zeros(4)
    e_f[dof] = (0.5, 1.0, 0.05, 0.05)[dof]  # about 2 mm or 2 mrad of deviation
    for _ in range(3000):  # 30 s, many t_s_adm
        f_c = coupling(jd, adm.step(e_f, False))
        q = dmp.step(f_c)
    dy = np.linalg.solve(jd, q - q0)
    want = G_ADM * e_f
    assert dy[dof] == pytest.approx(want[dof], rel=0.01)
    others = np.delete(dy, dof)
    assert np.all(np.abs(others) < 1e-6 * abs(want[dof]))  # linear: exactly decoupled


def test_sing_pin_makes_f_h_decay_smoothly_instead_of_dropping():
    adm = paper_filter()
    e_f = np.array([1.0, 1.0, 0.1, 0.1])
    for _ in range(3000):
        adm.step(e_f, False)
    f0 = adm.f_h.copy()
    np.testing.assert_allclose(f0, e_f * G_ADM / G_DMP, rtol=1e-4)
    n = 3000
    f = np.array([adm.step(e_f, True).copy() for _ in range(n)])
    t = np.arange(1, n + 1) * DT
    r = f / f0
    # no jump at the switching tick: zeroing the output instead would change F_H by f0 in one tick
    assert np.all(np.abs(f[0] - f0) < 1e-3 * np.abs(f0))
    assert np.all(np.diff(r, axis=0) <= 1e-12)  # monotone decay
    assert r.min() > -1e-6  # never crosses to the other sign (critically damped, from rest)
    for j in range(4):
        late = t >= 1.01 * TS_ADM[j]
        assert np.all(np.abs(r[late, j]) < 0.02)
        assert np.all(r[t < 0.9 * TS_ADM[j], j] > 0.02)  # ...but not before: it is H's own pace
        w = U_2PCT / TS_ADM[j]
        np.testing.assert_allclose(r[:, j], (1.0 + w * t) * np.exp(-w * t), rtol=0, atol=1e-4)


def test_sing_pin_ignores_the_input():
    a, b = paper_filter(), paper_filter()
    for _ in range(200):
        a.step(np.ones(4), False)
        b.step(np.ones(4), False)
    for k in range(50):
        fa = a.step(np.full(4, 100.0 * k), True)
        fb = b.step(np.full(4, -3.0), True)
        np.testing.assert_array_equal(fa, fb)


def test_reset_clears_the_filter():
    adm = paper_filter()
    for _ in range(100):
        adm.step(np.ones(4), False)
    adm.reset()
    np.testing.assert_array_equal(adm.f_h, np.zeros(4))
    fresh = paper_filter()
    np.testing.assert_array_equal(adm.step(np.ones(4), False), fresh.step(np.ones(4), False))


def test_coupling_is_jd_times_f_h():
    rng = np.random.default_rng(7)
    jd = rng.normal(size=(4, 4))
    f_h = rng.normal(size=4)
    want = np.array([sum(jd[i, k] * f_h[k] for k in range(4)) for i in range(4)])
    np.testing.assert_allclose(coupling(jd, f_h), want, rtol=1e-12)
    np.testing.assert_allclose(coupling(jacobian(T2_POSE), np.zeros(4)), np.zeros(4))


@pytest.mark.parametrize("seed", range(10))
def test_compiled_coupling_is_the_matrix_product(seed):
    rng = np.random.default_rng(seed)
    jd = jacobian(T2_POSE + rng.normal(scale=0.02, size=4))
    f_h = rng.normal(scale=10.0, size=4)
    np.testing.assert_allclose(_kernels.matvec4(jd.tolist(), f_h.tolist()), coupling(jd, f_h), rtol=1e-13, atol=1e-13)
