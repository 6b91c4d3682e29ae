"""controlcore.kinematics against shared/spec/kinematics.md and kinematics-values.md (known values,
lab data, FK behaviour, screw-theory properties).  Section numbers refer to kinematics.md."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.optimize import brentq

from controlcore import kinematics as kin

TOL_Q, TOL_OMEGA, TOL_DET, TOL_4DP = 1e-6, 1e-3, 1e-5, 5e-5  # kinematics-values.md; 4 printed decimals
PROPS = settings(max_examples=200, deadline=None, derandomize=True, database=None)
G = kin.PAPER_GEOMETRY

# name: pose, q, passive (q11 q12 q21 q22 q31 q32 q41), Omega (12 13 14 23 24 34), det J_D.  T1 end (lab) is
# printed rounded in kinematics-values.md; its exact value is in kinematics.md sec. 10.
NAMED = {
    "T2 paper": (
        (0.05, 0.73, 0.07, -0.02),
        (0.765992, 0.777306, 0.768664, 0.736817),
        (1.3726, 1.5786, 1.2388, 1.3449, 1.8868, 1.5486, 0.1361),
        (80.146, 56.114, 52.278, 43.740, 47.576, 3.836),
        0.02729,
    ),
    "T2 lab": (
        (0.0488, 0.7291, 0.0726, -0.024),
        (0.765661, 0.776016, 0.768654, 0.736090),
        (1.3740, 1.5802, 1.2386, 1.3435, 1.8901, 1.5486, 0.1379),
        (79.717, 56.596, 52.681, 43.687, 47.601, 3.915),
        0.02779,
    ),
    "T1 end paper": (
        (0.01, 0.70, 0.15, 0.31),
        (0.759097, 0.704587, 0.710142, 0.713863),
        (1.4008, 1.4499, 1.3937, 1.3963, 1.8305, 1.5668, 0.1974),
        (23.273, 39.921, 39.681, 63.194, 62.954, 0.240),
        0.01453,
    ),
    "T1 end lab": (
        (0.0166, 0.7076, 0.150447, 0.316777),
        (0.768037, 0.712879, 0.715052, 0.720065),
        (1.3931, 1.4488, 1.3890, 1.3995, 1.8164, 1.5677, 0.1863),
        (21.848, 38.316, 38.181, 60.164, 60.028, 0.136),
        0.01358,
    ),
    "T1 start lab": (
        (0.038310, 0.640040, 0.114319, 0.063530),
        (0.689015, 0.674843, 0.676793, 0.649712),
        (1.3648, 1.5432, 1.2369, 1.3339, 1.9108, 1.5463, 0.1728),
        (67.560, 54.140, 50.397, 58.300, 62.043, 3.742),
        0.03041,
    ),
}
T2 = np.array(NAMED["T2 paper"][0])

# kinematics-values.md, "T2 pose with psi swept": psi, q (4 dp), Omega_min [deg] (pair 34), |det J_D|.
SWEEP = """
-0.02 0.7660 0.7773 0.7687 0.7368 3.836 0.02729 | 0.00 0.7660 0.7753 0.7664 0.7368 3.621 0.02605
0.02 0.7660 0.7733 0.7642 0.7368 3.402 0.02479 | 0.04 0.7661 0.7714 0.7621 0.7368 3.177 0.02353
0.06 0.7662 0.7696 0.7599 0.7368 2.949 0.02226 | 0.08 0.7665 0.7677 0.7579 0.7368 2.718 0.02100
0.10 0.7667 0.7659 0.7558 0.7368 2.483 0.01974 | 0.12 0.7671 0.7642 0.7538 0.7368 2.247 0.01849
0.14 0.7675 0.7625 0.7519 0.7368 2.010 0.01725 | 0.16 0.7679 0.7609 0.7500 0.7368 1.772 0.01602
0.18 0.7685 0.7593 0.7481 0.7368 1.534 0.01480 | 0.20 0.7691 0.7578 0.7463 0.7368 1.299 0.01361
0.22 0.7697 0.7563 0.7446 0.7368 1.067 0.01243 | 0.24 0.7704 0.7549 0.7429 0.7368 0.839 0.01128
0.26 0.7712 0.7535 0.7412 0.7368 0.618 0.01016 | 0.28 0.7720 0.7522 0.7396 0.7368 0.405 0.00907
0.30 0.7729 0.7509 0.7381 0.7368 0.203 0.00801 | 0.32 0.7738 0.7497 0.7366 0.7368 0.016 0.00699
0.34 0.7748 0.7486 0.7351 0.7368 0.153 0.00600"""
SWEEP_ROWS = [tuple(map(float, r.split())) for r in SWEEP.replace("\n", "|").split("|") if r.strip()]


def t2_psi(psi):
    psi = np.asarray(psi, dtype=float)
    return np.stack(np.broadcast_arrays(T2[0], T2[1], T2[2], psi), axis=-1)


def reciprocal(wrench, twist):
    """Wrench (f; m) o twist (omega; v) = f . v + m . omega (sec. 6)."""
    return wrench[..., :3] @ twist[3:] + wrench[..., 3:] @ twist[:3]


def lengths_closed_form(y, g):
    """Sec. 3.2 / 2.2 written out independently of the module."""
    xm, zm, th, ps = y
    ct, st_ = math.cos(th), math.sin(th)
    base = [
        (-g.r1, 0.0),
        (g.r2 * math.cos(g.beta_fd), g.r2 * math.sin(g.beta_fd)),
        (g.r3 * math.cos(g.beta_fi), -g.r3 * math.sin(g.beta_fi)),
    ]
    mob = [(g.rm1, math.pi), (g.rm2, g.beta_md), (g.rm3, -g.beta_mi)]  # (radius, angle) of a1, b1, c1
    q = []
    for (bx, by), (rm, ang) in zip(base, mob, strict=True):
        p1 = (xm + rm * math.cos(ps + ang) * ct, rm * math.sin(ps + ang), zm - rm * math.cos(ps + ang) * st_)
        q.append(math.dist(p1, (bx, by, 0.0)))
    return np.array([*q, math.hypot(xm - g.d_s, zm)])


# ------------------------------------------------------------------------------- known values


def test_geometry_points_and_limits():
    assert_allclose(
        G.base_points, [[-0.4, 0, 0], [0, 0.4, 0], [0.2828, -0.2828, 0], [0.15, 0, 0]], atol=TOL_4DP, rtol=0
    )
    assert_allclose(G.platform_points, [[-0.3, 0], [0.1928, 0.2298], [0.0, -0.3]], atol=TOL_4DP, rtol=0)
    assert G.q_min == (0.6537, 0.6474, 0.6502, 0.5490)
    assert G.q_max == (0.9337, 0.9274, 0.9302, 0.8290)
    assert kin.LAB_START_POSE == NAMED["T1 start lab"][0]
    assert kin.OMEGA_PAIRS == ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))


@pytest.mark.parametrize("name", NAMED)
def test_named_pose_values(name):
    y, q, passive, omega, det = NAMED[name]
    assert_allclose(kin.inverse_kinematics(y), q, atol=TOL_Q, rtol=0)
    assert_allclose(kin.passive_angles(y), passive, atol=TOL_4DP, rtol=0)
    assert_allclose(kin.omega_angles(y), omega, atol=TOL_OMEGA, rtol=0)
    om_min, pair = kin.omega_min(kin.omega_angles(y))
    assert om_min == pytest.approx(min(omega), abs=TOL_OMEGA) and tuple(pair) == (2, 3)
    assert kin.det_jd(y) == pytest.approx(det, abs=TOL_DET)
    e = kin.evaluate_pose(y)
    assert e.pair == (2, 3) and e.omega_min_deg == pytest.approx(min(omega), abs=TOL_OMEGA)
    assert e.det_jd == pytest.approx(det, abs=TOL_DET)


@pytest.mark.parametrize("row", SWEEP_ROWS, ids=lambda r: f"psi={r[0]:+.2f}")
def test_psi_sweep_table(row):
    y = t2_psi(row[0])
    assert_allclose(kin.inverse_kinematics(y), row[1:5], atol=TOL_4DP, rtol=0)
    om_min, pair = kin.omega_min(kin.omega_angles(y))
    assert om_min == pytest.approx(row[5], abs=TOL_OMEGA) and tuple(pair) == (2, 3)
    assert abs(kin.det_jd(y)) == pytest.approx(row[6], abs=TOL_DET)


def _sweep(step):
    psi = np.round(-0.02 + step * np.arange(round(0.36 / step) + 1), 8)  # the table's range [-0.02, 0.34]
    y = t2_psi(psi)
    return psi, kin.omega_min(kin.omega_angles(y))[0], np.abs(kin.det_jd(y))


def test_psi_sweep_facts():
    # The printed facts (0.1410, 0.1770, 0.002 deg at 0.3220) are exactly what a 1e-3 sweep gives ...
    psi, om, det = _sweep(1e-3)
    assert psi[np.argmax(om < 2.0)] == 0.141 and psi[np.argmax(det < 0.015)] == 0.177
    assert psi[np.argmin(om)] == 0.322 and round(om.min(), 3) == 0.002
    # ... while the true crossings (1e-4 sweep, brentq) lie inside the preceding 1e-3 interval:
    # Omega_min = 2 at 0.14081, |det| = 0.015 at 0.17673, Omega_34 = 0 at 0.32181.
    psi, om, det = _sweep(1e-4)
    assert psi[np.argmax(om < 2.0)] == 0.1409 and psi[np.argmax(det < 0.015)] == 0.1768
    assert psi[np.argmin(om)] == 0.3218 and om.min() < 1e-3
    cross = brentq(lambda p: kin.evaluate_pose(t2_psi(p)).omega_min_deg - 2.0, 0.10, 0.20, xtol=1e-12)
    assert 0.140 < cross <= 0.141
    cross = brentq(lambda p: abs(kin.evaluate_pose(t2_psi(p)).det_jd) - 0.015, 0.10, 0.20, xtol=1e-12)
    assert 0.176 < cross <= 0.177


def test_lab_joint_file_is_ik_of_cartesian_file(lab_dir):
    cart = np.loadtxt(lab_dir / "ref_cart_TRR15_CF1_VS1.txt")
    qinde = np.loadtxt(lab_dir / "ref_qinde_TRR15_CF1_VS1.txt")
    assert cart.shape == qinde.shape == (4755, 4)
    assert_allclose(kin.inverse_kinematics(cart), qinde, atol=TOL_Q, rtol=0)


# ------------------------------------------------------------------------------- forward kinematics


def _named_fk_runs(**kw):
    rng = np.random.default_rng(20240730)
    scale = np.array([3e-3, 3e-3, 3e-2, 3e-2])  # a few mm, a few centi-rad
    for y, *_ in NAMED.values():
        y = np.array(y)
        for _ in range(20):
            guess = y + scale * rng.standard_normal(4)
            yield y, kin.forward_kinematics(kin.inverse_kinematics(y), guess, **kw)


def test_fk_round_trip_named_poses():
    for y, res in _named_fk_runs():
        assert res.det_jd > 0 and res.iterations <= 6
        assert np.abs(kin.inverse_kinematics(res.y) - kin.inverse_kinematics(y)).max() < 1e-12
        # the stop rule max|r| < 1e-13 bounds the pose error by ||J_D^-1||_inf 1e-13 (first order) ...
        assert np.abs(res.y - y).max() <= np.abs(np.linalg.inv(kin.jacobian(y))).sum(1).max() * 1e-13
    # ... and with a residual tolerance at the rounding floor the spec's 1.1e-12 holds from every guess
    assert max(np.abs(res.y - y).max() for y, res in _named_fk_runs(tol_m=1e-14)) < 1.1e-12


def test_fk_round_trip_named_poses_spec_bound():
    # the default stop max|r| < 1e-13 m keeps the pose error within the spec's 1.1e-12 from every guess
    assert max(np.abs(res.y - y).max() for y, res in _named_fk_runs()) < 1.1e-12


def test_fk_second_assembly_mode_of_t2():
    q = kin.inverse_kinematics(T2)
    res = kin.forward_kinematics(q, (0.1518, 0.7368, -0.1985, 0.5519))
    assert_allclose(res.y, (0.1518, 0.7368, -0.1985, 0.5519), atol=TOL_4DP, rtol=0)
    assert res.det_jd == pytest.approx(-0.018, abs=5e-4)
    assert_allclose(kin.inverse_kinematics(res.y), q, atol=1e-12, rtol=0)


def test_fk_assembly_change_raises():
    # A guess with det J_D > 0 between T2 and its second solution, from which Newton lands on the latter.
    guess = (0.0958, 0.7331, -0.0508, 0.2374)
    assert kin.det_jd(guess) > 0
    with pytest.raises(kin.FKError, match="assembly mode"):
        kin.forward_kinematics(kin.inverse_kinematics(T2), guess)


def test_fk_non_convergence_raises():
    q = kin.inverse_kinematics(T2)
    with pytest.raises(kin.FKError, match="did not converge"):
        kin.forward_kinematics(q, NAMED["T1 end lab"][0], max_iter=1)
    with pytest.raises(kin.FKError):
        kin.forward_kinematics((np.nan, 0.7, 0.7, 0.7))
    with pytest.raises(ValueError):
        kin.forward_kinematics((0.7, 0.7, 0.7))
    assert kin.forward_kinematics(q, T2).iterations == 0


@pytest.mark.parametrize(
    "q, guess",
    [
        ((2.0,) * 4, T2),
        ((0.1,) * 4, T2),
        ((0.1,) * 4, kin.LAB_START_POSE),
        ((2.0,) * 4, kin.LAB_START_POSE),
    ],
)
def test_fk_unreachable_lengths_raise(q, guess):
    with pytest.raises(kin.FKError):
        kin.forward_kinematics(q, guess)


def test_fk_never_returns_platform_below_base():
    # Newton from here converges to the mirror image (0.05, -0.73, 18.78, 12.55): refused, not returned.
    with pytest.raises(kin.FKError, match="mirror"):
        kin.forward_kinematics(kin.inverse_kinematics(T2), (0.0968, 0.7331, -0.0535, 0.2431))


def test_fk_wraps_angles():
    res = kin.forward_kinematics(kin.inverse_kinematics(T2), T2 + [0.0, 0.0, 0.0, 2 * math.pi])
    assert_allclose(res.y, T2, atol=1e-12, rtol=0)


def test_fk_table_reproduces_t1(lab_dir):
    cart = np.loadtxt(lab_dir / "ref_cart_TRR15_CF1_VS1.txt")
    qinde = np.loadtxt(lab_dir / "ref_qinde_TRR15_CF1_VS1.txt")
    y = kin.forward_kinematics_table(qinde, cart[0])
    # Both files are rounded to 5e-7: qinde = IK(y_true) + e, cart = y_true + d, |e|, |d| <= 5e-7, so to
    # first order |FK(qinde) - cart|_k <= sum_i |J_D^-1|_ki 5e-7 + 5e-7 (cond(J_D) <= 32: up to 1.3e-5).
    bound = np.abs(np.linalg.inv(kin.jacobian(cart))).sum(-1) * 5e-7 + 5e-7
    assert np.all(np.abs(y - cart) <= 1.05 * bound)
    assert np.abs(y - cart).max() < 1.5e-5


# ------------------------------------------------------------------------------- properties

_ws = st.tuples(st.floats(-0.05, 0.10), st.floats(0.62, 0.78), st.floats(-0.1, 0.25), st.floats(-0.3, 0.3))


def _reachable(y, min_det=1e-3):
    q = kin.inverse_kinematics(y)
    return bool(np.all((q >= G.q_min_array) & (q <= G.q_max_array)) and abs(kin.det_jd(y)) > min_det)


workspace = _ws.map(np.array).filter(_reachable)
small = st.tuples(*[st.floats(-1e-3, 1e-3)] * 4).map(np.array)


@PROPS
@given(workspace, small)
def test_prop_fk_inverts_ik(y, dy):
    res = kin.forward_kinematics(kin.inverse_kinematics(y), y + dy)
    assert_allclose(res.y, y, atol=1e-9, rtol=0)


@PROPS
@given(workspace)
def test_prop_jacobian_is_derivative_of_ik(y):
    # Central differences: truncation h^2/6 |q'''| ~ 1e-13, rounding ~ eps |q| / h ~ 2e-10 for h = 1e-6;
    # 1e-6 is far above both and far below any wrong entry (J_D entries are O(0.01 .. 1)).
    h = 1e-6
    fd = np.stack(
        [(kin.inverse_kinematics(y + h * e) - kin.inverse_kinematics(y - h * e)) / (2 * h) for e in np.eye(4)], axis=-1
    )
    assert_allclose(kin.jacobian(y), fd, atol=1e-6, rtol=0)


@PROPS
@given(workspace)
def test_prop_joint_points_span_the_ik_lengths(y):
    base, platform = kin.joint_points(y)
    assert_allclose(np.linalg.norm(platform - base, axis=-1), kin.inverse_kinematics(y), atol=1e-12, rtol=0)
    assert_allclose(base, G.base_points, atol=0, rtol=0)
    assert_allclose(platform[3], [y[0], 0.0, y[1]], atol=0, rtol=0)
    # the mobile anchors lie on the platform plane, at their radii from Om (sec. 2.2)
    n = np.array([math.sin(y[2]), 0.0, math.cos(y[2])])
    assert_allclose((platform[:3] - platform[3]) @ n, 0.0, atol=1e-12)
    assert_allclose(np.linalg.norm(platform[:3] - platform[3], axis=-1), [G.rm1, G.rm2, G.rm3], atol=1e-12)
    table_base, table_platform = kin.joint_points(np.stack((y, T2)))
    assert table_base.shape == table_platform.shape == (2, 4, 3)
    assert_allclose(table_platform[0], platform, atol=0, rtol=0)


@PROPS
@given(workspace)
def test_prop_ots_reciprocity(y):
    tw, cw = kin.tws(y), kin.constraint_wrenches(y)
    for o in (kin.ots(y), kin.ots_nullspace(y)):
        assert_allclose(np.linalg.norm(o[:, :3], axis=1), 1.0, atol=1e-12)
        for i in range(4):
            assert_allclose(reciprocal(np.delete(tw, i, axis=0), o[i]), 0.0, atol=1e-12)
            assert_allclose(reciprocal(cw, o[i]), 0.0, atol=1e-12)
            assert abs(reciprocal(tw[i], o[i])) > 1e-9  # actuator i does drive its own OTS


@PROPS
@given(workspace)
def test_prop_ots_methods_agree_up_to_sign(y):
    a, b = kin.ots(y), kin.ots_nullspace(y)
    assert_allclose(a * np.sign(np.sum(a * b, axis=1))[:, None], b, atol=1e-9, rtol=0)


@PROPS
@given(workspace)
def test_prop_evaluate_pose_matches_vectorised(y):
    e = kin.evaluate_pose(y)
    om = kin.omega_angles(y)
    assert_allclose(e.q, kin.inverse_kinematics(y), atol=1e-12, rtol=0)
    assert_allclose(e.jd, kin.jacobian(y), atol=1e-12, rtol=0)
    assert e.det_jd == pytest.approx(float(kin.det_jd(y)), abs=1e-12)
    assert_allclose(e.omega_deg, om, atol=1e-12, rtol=0)
    om_min, pair = kin.omega_min(om)
    assert e.omega_min_deg == pytest.approx(float(om_min), abs=1e-12)
    if np.sort(om)[1] - np.sort(om)[0] > 1e-9:
        assert e.pair == tuple(pair)


_VEC_FUNCS = (
    "inverse_kinematics",
    "jacobian",
    "det_jd",
    "omega_angles",
    "tws",
    "constraint_wrenches",
    "ots",
    "passive_angles",
    "limb_normal_angles",
)


@PROPS
@given(st.lists(_ws.map(np.array), min_size=1, max_size=6))
def test_prop_vectorised_equals_per_row(rows):
    table = np.array(rows)
    for name in _VEC_FUNCS:
        f = getattr(kin, name)
        assert_allclose(f(table), np.array([f(r) for r in rows]), atol=1e-13, rtol=0, err_msg=name)
        assert f(np.broadcast_to(table, (2, *table.shape))).shape[:2] == (2, len(rows))
    m, p = kin.omega_min(kin.omega_angles(table))
    per_row = [kin.omega_min(kin.omega_angles(r)) for r in rows]
    assert_allclose(m, [r[0] for r in per_row], atol=1e-13)
    assert_allclose(p, [r[1] for r in per_row])


def test_ots_nullspace_vectorised():
    table = np.array([v[0] for v in NAMED.values()])
    assert_allclose(kin.ots_nullspace(table), np.array([kin.ots_nullspace(r) for r in table]), atol=1e-13)


@PROPS
@given(_ws.map(np.array))
def test_prop_omega_folded(y):
    om = kin.omega_angles(y)
    assert np.all((om >= 0) & (om <= 90)) and np.all(kin.evaluate_pose(y).omega_deg <= 90)


# ------------------------------------------------------------------------------- geometry


PAPER_VECTOR = (0.4, 0.4, 0.4, 0.15, math.pi / 2, math.pi / 4, 0.3, 0.3, 0.3, math.radians(50), math.pi / 2)


def test_geometry_from_vector_is_paper():
    g = kin.Geometry.from_vector(PAPER_VECTOR)
    assert_allclose(g.base_points, G.base_points, atol=1e-15)
    assert_allclose(g.platform_points, G.platform_points, atol=1e-15)
    assert g.q_min == G.q_min and g.q_max == G.q_max
    for y, *_ in NAMED.values():
        assert_allclose(kin.inverse_kinematics(y, g), lengths_closed_form(y, G), atol=1e-15)


@pytest.mark.parametrize(
    "override, limbs", [({"rm3": 0.25}, [2]), ({"rm2": 0.28, "beta_md": 0.9}, [1]), ({"r1": 0.45, "d_s": 0.1}, [0, 3])]
)
def test_geometry_override(override, limbs):
    vec = (
        dict(
            zip(
                ("r1", "r2", "r3", "d_s", "beta_fd", "beta_fi", "rm1", "rm2", "rm3", "beta_md", "beta_mi"),
                PAPER_VECTOR,
                strict=True,
            )
        )
        | override
    )
    g = kin.Geometry(**vec)
    for y, *_ in NAMED.values():
        q = kin.inverse_kinematics(y, g)
        assert_allclose(q, lengths_closed_form(y, g), atol=1e-14)
        changed = np.abs(q - kin.inverse_kinematics(y)) > 1e-5  # only the limbs the override touches
        assert changed.tolist() == [i in limbs for i in range(4)]
        assert_allclose(kin.evaluate_pose(y, g).q, q, atol=1e-14)
        assert_allclose(kin.evaluate_pose(y, g).jd, kin.jacobian(y, g), atol=1e-14)
        y2 = kin.forward_kinematics(q, np.array(y) + 1e-3, g).y
        assert_allclose(y2, y, atol=1e-10)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"r1": -0.4}, "r1"),
        ({"rm2": 0.0}, "rm2"),
        ({"rm3": math.nan}, "rm3"),
        ({"beta_md": math.inf}, "beta_md"),
        ({"d_s": math.nan}, "d_s"),
        ({"q_min": (0.95, 0.6474, 0.6502, 0.549)}, "actuator 1 .*q_min"),
        ({"q_max": (0.9337, 0.9274, 0.9302, math.nan)}, "actuator 4"),
        ({"q_min": (0.6, 0.6, 0.6)}, "q_min"),
    ],
)
def test_bad_geometry_raises(kwargs, field):
    with pytest.raises(ValueError, match=field):
        kin.Geometry(**kwargs)


def test_bad_geometry_vector_raises():
    with pytest.raises(ValueError, match="11 parameters"):
        kin.Geometry.from_vector(PAPER_VECTOR[:10])


# ------------------------------------------------------------------------------- limits, singularity


def test_limit_violations():
    assert kin.limit_violations(T2) == []
    v = kin.limit_violations((0.15, 0.78, 0.4, 0.0))  # q13 = 0.9377 > 0.9337, nothing else
    assert len(v) == 1 and v[0].startswith("q13") and "above" in v[0]
    y = (-0.035, 0.655, 0.226, -0.01)  # limb 3 at 39.04 deg from the platform normal
    d = lengths_closed_form(y, G)[2]
    u, w = 0.3 * math.cos(y[3] - math.pi / 2), 0.3 * math.sin(y[3] - math.pi / 2)  # sec. 2.2, C1
    c1 = np.array([y[0] + u * math.cos(y[2]), w, y[1] - u * math.sin(y[2])])
    ang = math.degrees(math.acos((c1 - G.base_points[2]) @ (math.sin(y[2]), 0, math.cos(y[2])) / d))
    assert ang == pytest.approx(math.degrees(kin.limb_normal_angles(y)[2]), abs=1e-9) and ang > 38
    v = kin.limit_violations(y)
    assert len(v) == 1 and "spherical joint of limb 3" in v[0]


def test_exact_type_ii_singularity_on_t2_sweep():
    psi = brentq(lambda p: float(kin.det_jd(t2_psi(p))), 0.45, 0.55, xtol=1e-15)
    assert psi == pytest.approx(0.4924, abs=1e-3)
    y = t2_psi(psi)
    e = kin.evaluate_pose(y)
    assert abs(e.det_jd) < 1e-12 and e.omega_min_deg < 1e-3
    assert kin.omega_min(kin.omega_angles(y))[0] < 1e-3
    assert np.all(np.isfinite(kin.ots(y))) and kin.limit_violations(y) == []


def test_within_limits_vectorised_agrees_with_the_violation_list(lab_dir):
    probes = np.array([T2, (0.15, 0.78, 0.4, 0.0), (-0.035, 0.655, 0.226, -0.01), (0.0, 0.95, 0.0, 0.0)])
    assert kin.within_limits(probes).tolist() == [not kin.limit_violations(p) for p in probes]
    assert kin.within_limits(probes).tolist() == [True, False, False, False]
    assert kin.within_limits(np.loadtxt(lab_dir / "ref_cart_TE0_CF1_VFS1.txt")).all()


def test_evaluate_pose_gives_the_array_functions_values():
    for y, *_ in NAMED.values():
        ind = kin.evaluate_pose(y)
        np.testing.assert_allclose(ind.jd, kin.jacobian(y), rtol=0, atol=1e-14)
        np.testing.assert_allclose(ind.q, kin.inverse_kinematics(y), rtol=0, atol=1e-15)
        om_min, pair = kin.omega_min(kin.omega_angles(y))
        assert ind.omega_min_deg == pytest.approx(float(om_min), abs=1e-9) and ind.pair == tuple(pair.tolist())
        assert ind.det_jd == pytest.approx(float(kin.det_jd(y)), rel=1e-12)
