"""DMP as a designed mass-spring-damper (paper sec. III, eqs. 1-9, Appendix A)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.signal import cont2discrete

from controlcore import _kernels
from controlcore.dmp import DMP, PhaseBasis, design_msd, zoh_coefficients, zoh_msd
from controlcore.kinematics import inverse_kinematics
from controlcore.tables import lab_table

# omega_n t at which 1 - (1 + u) e^-u reaches 98 %, solved here independently of the module's constant.
U_2PCT = brentq(lambda u: (1.0 + u) * math.exp(-u) - 0.02, 1.0, 20.0)


def critical_step(w: float, t: np.ndarray) -> np.ndarray:
    """Unit step response of a critically damped second-order system with unit static gain."""
    return 1.0 - (1.0 + w * t) * np.exp(-w * t)


def settling_time(t: np.ndarray, y: np.ndarray, final: float, band: float = 0.02) -> float:
    """Last entry into the band, interpolated linearly between the samples around it."""
    out = np.flatnonzero(np.abs(y - final) > band * abs(final))
    k = int(out[-1])
    y0, y1 = y[k] - final, y[k + 1] - final
    edge = -band * abs(final) if y0 < 0 else band * abs(final)
    return float(t[k] + (edge - y0) / (y1 - y0) * (t[k + 1] - t[k]))


def coupled_step(design, dt: float, steps: int, f_c: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    dmp = DMP(design, dt_s=dt).fit(np.zeros((steps + 10, 1)))
    y = np.array([dmp.step([f_c])[0] for _ in range(steps)])
    return np.arange(1, steps + 1) * dt, y


@pytest.fixture(scope="module")
def t1() -> np.ndarray:
    return lab_table("T1")


# -- design_msd --------------------------------------------------------------------------------------


def test_paper_rule_gives_the_papers_numbers():
    d = design_msd(0.001, 0.2, rule="paper")
    np.testing.assert_allclose([d.k[0], d.d[0], d.m[0]], [1000.0, 100.0, 2.5], rtol=1e-12)


@pytest.mark.parametrize(("gain", "ts"), [(0.001, 0.2), (0.004, 4.0), ([0.001, 0.04], [0.5, 2.0])])
def test_exact_rule_is_critically_damped_with_the_static_gain(gain, ts):
    d = design_msd(gain, ts)
    np.testing.assert_allclose(d.d**2, 4.0 * d.k * d.m, rtol=1e-12)
    np.testing.assert_allclose(1.0 / d.k, gain, rtol=1e-12)
    np.testing.assert_allclose(d.gain, gain, rtol=1e-12)
    np.testing.assert_allclose(d.omega_n, U_2PCT / np.asarray(ts), rtol=1e-4)


@pytest.mark.parametrize(
    ("args", "kwargs", "name"),
    [
        ((0.0, 0.2), {}, "gain"),
        ((-1.0, 0.2), {}, "gain"),
        ((math.nan, 0.2), {}, "gain"),
        ((0.001, 0.0), {}, "settling_s"),
        ((0.001, math.inf), {}, "settling_s"),
        ((0.001, 0.2), {"rule": "fast"}, "rule"),
    ],
)
def test_design_msd_rejects_bad_inputs_naming_the_argument(args, kwargs, name):
    with pytest.raises(ValueError, match=name):
        design_msd(*args, **kwargs)


# -- step response to a coupling (eqs. 5-9) ------------------------------------------------------------


@pytest.mark.parametrize("ts", [0.2, 0.5])
def test_exact_design_settles_at_ts_without_overshoot(ts):
    g = 0.001
    t, y = coupled_step(design_msd(g, ts), 0.001, round(10 * ts / 0.001))
    final = g * 1.0
    assert settling_time(t, y, final) == pytest.approx(ts, rel=0.02)
    assert y.max() <= final * (1.0 + 1e-9)
    assert y[-1] == pytest.approx(final, rel=1e-9)


@pytest.mark.parametrize("ts", [0.2, 0.5])
def test_paper_rule_settles_later_than_ts(ts):
    # Eq. 39 (t_s = 4 / omega_n) is the envelope rule; a double pole is still 9 % short there.
    t, y = coupled_step(design_msd(0.001, ts, rule="paper"), 0.001, round(10 * ts / 0.001))
    ratio = settling_time(t, y, 0.001) / ts
    assert ratio == pytest.approx(U_2PCT / 4.0, rel=0.01)
    assert 1.4 < ratio < 1.5


# -- zoh_msd ----------------------------------------------------------------------------------------


def test_stepped_response_matches_the_critically_damped_closed_form():
    design = design_msd(0.001, 0.2)
    t, y = coupled_step(design, 0.001, 1000)
    w = float(np.sqrt(design.k[0] / design.m[0]))
    np.testing.assert_allclose(y / 0.001, critical_step(w, t), rtol=0, atol=1e-12)


@pytest.mark.parametrize(("rule", "dt"), [("exact", 0.01), ("paper", 0.01), ("exact", 0.001)])
def test_zoh_matches_scipy_cont2discrete(rule, dt):
    design = design_msd([0.001, 0.004, 0.04], [0.2, 4.0, 2.0], rule)
    phi, gam = zoh_msd(design, dt)
    for i in range(3):
        m, d, k = design.m[i], design.d[i], design.k[i]
        a = np.array([[0.0, 1.0], [-k / m, -d / m]])
        b = np.array([[0.0], [1.0 / m]])
        ad, bd, *_ = cont2discrete((a, b, np.eye(2), np.zeros((2, 1))), dt, method="zoh")
        np.testing.assert_allclose(phi[i], ad, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(gam[i], bd[:, 0], rtol=1e-10, atol=1e-16)


# -- learning a demonstration ---------------------------------------------------------------------------


def test_fit_reproduces_the_lab_t1_pose_table(t1):
    r = DMP(design_msd(0.001, 0.2)).fit(t1).rollout()
    assert r.shape == t1.shape
    rms = np.sqrt(np.mean((r - t1) ** 2, axis=0))
    assert np.all(rms[:2] < 1e-3)  # m
    assert np.all(rms[2:] < 5e-3)  # rad
    assert np.abs(r - t1).max() < 5e-3


def test_fit_reproduces_the_joint_table_and_converges_to_the_goal(t1):
    q = inverse_kinematics(t1)
    dmp = DMP(design_msd(0.001, 0.2)).fit(q)
    r = dmp.rollout(len(q) + 300)
    rms = np.sqrt(np.mean((r[: len(q)] - q) ** 2, axis=0))
    assert np.all(rms < 1e-3)
    np.testing.assert_allclose(r[-1], q[-1], rtol=0, atol=1e-6)


def test_holds_the_goal_long_after_the_demonstration(t1):
    # Far past the end the phase leaves every basis function; the forcing must stay 0, not 0/0.
    q = inverse_kinematics(t1)
    r = DMP(design_msd(0.001, 0.2)).fit(q).rollout(len(q) + 1500)
    assert np.all(np.isfinite(r))
    np.testing.assert_allclose(r[-1], q[-1], rtol=0, atol=1e-6)


# -- coupling: linear, time invariant, independent of tau (eq. 9) ----------------------------------------


def test_constant_coupling_adds_the_static_gain_step_response(t1):
    q = inverse_kinematics(t1)
    design = design_msd(0.001, 0.2)
    dmp = DMP(design).fit(q)
    c = np.array([1.0, -2.0, 0.5, 3.0])
    dev = dmp.rollout(f_c=c) - dmp.rollout()
    t = np.arange(len(q)) * 0.01
    w = float(design.omega_n[0])
    np.testing.assert_allclose(dev, 0.001 * c * critical_step(w, t)[:, None], rtol=0, atol=1e-9 * 0.003)
    np.testing.assert_allclose(dev[-1], 0.001 * c, rtol=1e-9)


def test_coupling_response_does_not_depend_on_the_demonstration_length():
    design = design_msd(0.001, 0.2)
    c = np.array([2.0, -1.0])
    devs = []
    for seconds in (10.0, 40.0):
        s = np.linspace(0.0, 1.0, round(seconds / 0.01) + 1)[:, None]
        demo = np.hstack((0.7 + 0.05 * np.sin(np.pi * s), 0.1 * s**2))
        dmp = DMP(design).fit(demo)
        devs.append((dmp.rollout(800, f_c=c) - dmp.rollout(800))[1:])
    np.testing.assert_allclose(devs[0], devs[1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(devs[0][-1], 0.001 * c, rtol=1e-6)


# -- lookahead --------------------------------------------------------------------------------------


@pytest.mark.parametrize("steps", [1, 5])
def test_lookahead_predicts_step_without_touching_the_state(t1, steps):
    dmp = DMP(design_msd(0.001, 0.2)).fit(inverse_kinematics(t1))
    for _ in range(500):
        dmp.step([0.5, -0.5, 2.0, 1.0])  # a state with velocity and some coupling history
    before = (dmp.y.copy(), dmp.v.copy(), dmp.x, dmp.n)
    cand = np.array([[1.0, 1.0, 0.0, 0.0], [1.0, -1.0, 0.0, 0.0], [-3.0, 1.0, 2.0, 0.0], [0.0, 0.0, -1.0, 5.0]])
    got = dmp.lookahead(cand, steps)
    assert got.shape == (4, 4)
    np.testing.assert_array_equal(dmp.y, before[0])
    np.testing.assert_array_equal(dmp.v, before[1])
    assert (dmp.x, dmp.n) == before[2:]
    for row, f in zip(got, cand, strict=True):
        other = copy.deepcopy(dmp)
        for _ in range(steps):
            want = other.step(f)
        np.testing.assert_allclose(row, want, rtol=0, atol=1e-13)


# -- phase and basis ----------------------------------------------------------------------------------


@pytest.mark.parametrize(("tau", "alpha"), [(47.54, 4.0), (10.0, 2.5)])
def test_phase_decays_to_exp_minus_alpha_at_tau(tau, alpha):
    basis = PhaseBasis.for_duration(tau, 0.01, alpha)
    x = basis.phase(round(tau / 0.01) + 1)
    assert x[0] == 1.0
    assert x[-1] == pytest.approx(math.exp(-alpha), rel=1e-10)
    assert np.all(np.diff(x) < 0.0)


def test_windowed_evaluation_equals_the_full_sum(t1):
    for demo in (t1, inverse_kinematics(t1)):
        dmp = DMP(design_msd(0.001, 0.2)).fit(demo)
        b, w = dmp.basis_, dmp.weights_
        xs = b.phase(len(demo))
        got = np.array([b.evaluate(w, x) for x in xs])
        psi = np.exp(-b.widths[None, :] * (xs[:, None] - b.centers[None, :]) ** 2)
        full = (psi @ w) * (xs / psi.sum(axis=1))[:, None]
        # relative to each DOF's range: the window drops basis functions weighing < exp(-18)
        scale = np.abs(full).max(axis=0)
        assert np.all(np.abs(got - full).max(axis=0) <= 1e-9 * scale)


# -- bad input -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "demo",
    [np.linspace(0.0, 1.0, 50), np.array([[0.0, np.nan]] * 10), np.zeros((2, 4)), np.array([[0.0, np.inf]] * 5)],
    ids=["1-D", "NaN", "two rows", "inf"],
)
def test_bad_demonstrations_are_refused(demo):
    with pytest.raises(ValueError):
        DMP(design_msd(0.001, 0.2)).fit(demo)


def test_rollout_and_reset_before_fit_raise():
    dmp = DMP(design_msd(0.001, 0.2))
    with pytest.raises(RuntimeError):
        dmp.rollout()
    with pytest.raises(RuntimeError):
        dmp.reset()


def test_stepping_before_fit_raises_runtime_error():
    dmp = DMP(design_msd(0.001, 0.2))
    with pytest.raises(RuntimeError):
        dmp.step()
    with pytest.raises(RuntimeError):
        dmp.lookahead(np.zeros((4, 1)))


@pytest.mark.parametrize("n", [4, 3, 1])
def test_compiled_step_is_phi_and_gamma_applied(n):
    """_kernels.msd_step against zoh_msd's Phi, Gamma in numpy, its extra inputs summed into u."""
    rng = np.random.default_rng(n)
    design = design_msd(np.full(n, 0.001), np.linspace(0.2, 0.4, n))
    phi, gamma = zoh_msd(design, 0.01)
    y, v, u, f1, f2 = (rng.normal(size=n) for _ in range(5))
    state = np.einsum("nij,nj->ni", phi, np.column_stack((y, v))) + gamma * (u + f1 + f2)[:, None]
    got_y, got_v = _kernels.msd_step(zoh_coefficients(phi, gamma), y.tolist(), v.tolist(), u.tolist(), f1, f2.tolist())
    np.testing.assert_allclose(got_y, state[:, 0], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(got_v, state[:, 1], rtol=1e-13, atol=1e-15)
    with pytest.raises(ValueError, match="entries"):
        _kernels.msd_step(zoh_coefficients(phi, gamma), y.tolist(), v.tolist(), [0.0] * (n + 1))
