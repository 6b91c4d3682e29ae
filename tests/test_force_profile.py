"""Force reference on the DMP's phase (paper sec. IV, eqs. 13-14)."""

from __future__ import annotations

import numpy as np
import pytest

from controlcore.dmp import DMP, design_msd
from controlcore.force_profile import ForceProfile, admittance_error
from controlcore.tables import lab_table

DT = 0.01


def smoothstep(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def synthetic_force_table(rows: int) -> np.ndarray:
    """A plausible therapist's force plan: ramps and holds of tens of N, a bell push, a few N·m."""
    t = np.arange(rows) * DT
    return np.column_stack(
        (
            30.0 * smoothstep(t, 5.0, 12.0) - 30.0 * smoothstep(t, 30.0, 38.0),  # f_xm [N]
            -20.0 * np.exp(-0.5 * ((t - 20.0) / 3.0) ** 2) + 5.0 * smoothstep(t, 2.0, 6.0),  # f_zm [N]
            3.0 * np.sin(np.pi * t / t[-1]) ** 2,  # m_theta [N·m]
            -4.0 * smoothstep(t, 10.0, 14.0) + 4.0 * smoothstep(t, 34.0, 38.0),  # m_psi [N·m]
        )
    )


@pytest.fixture(scope="module")
def t1_dmp() -> DMP:
    return DMP(design_msd(0.001, 0.2), DT).fit(lab_table("T1"))


def test_gka_reproduces_a_force_table_within_one_percent_of_its_range(t1_dmp):
    rows = round(t1_dmp.tau_ / DT) + 1
    table = synthetic_force_table(rows)
    fp = ForceProfile(t1_dmp.basis_).fit(table)
    ref = np.array([fp.reference(x) for x in t1_dmp.basis_.phase(rows)])
    err = np.abs(ref - table).max(axis=0)
    assert np.all(err <= 0.01 * np.ptp(table, axis=0))
    # and not by accident: the table has real content on every column
    assert np.all(np.ptp(table, axis=0) > 2.0)


def test_reference_follows_the_phase_of_the_running_dmp(t1_dmp):
    # F_ref is read at the DMP's own x (eq. 13): after n steps, x = decay^n picks row n of the table.
    rows = round(t1_dmp.tau_ / DT) + 1
    table = synthetic_force_table(rows)
    fp = ForceProfile(t1_dmp.basis_).fit(table)
    dmp = DMP(design_msd(0.001, 0.2), DT).fit(lab_table("T1"))
    for _ in range(2000):
        dmp.step()
    assert dmp.x == pytest.approx(t1_dmp.basis_.phase(2001)[-1], rel=1e-12)
    assert np.all(np.abs(fp.reference(dmp.x) - table[2000]) <= 0.01 * np.ptp(table, axis=0))


def test_lab_t2_zero_force_table_gives_exactly_zero():
    pose = lab_table("T2")
    force = lab_table("T2_force")
    assert force.shape == pose.shape
    assert not force.any()
    dmp = DMP(design_msd(0.001, 0.2), DT).fit(pose)
    fp = ForceProfile(dmp.basis_).fit(force)
    xs = dmp.basis_.phase(len(force) + 500)
    assert all(np.all(fp.reference(x) == 0.0) for x in xs[::7])
    assert np.all(fp.reference(xs[-1]) == 0.0)


@pytest.mark.parametrize("delta", [-1, 1, 100])
def test_wrong_row_count_is_refused(t1_dmp, delta):
    rows = round(t1_dmp.tau_ / DT) + 1
    with pytest.raises(ValueError, match="row"):
        ForceProfile(t1_dmp.basis_).fit(np.zeros((rows + delta, 4)))


def test_non_finite_or_one_dimensional_table_is_refused(t1_dmp):
    rows = round(t1_dmp.tau_ / DT) + 1
    bad = np.zeros((rows, 4))
    bad[100, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        ForceProfile(t1_dmp.basis_).fit(bad)
    with pytest.raises(ValueError):
        ForceProfile(t1_dmp.basis_).fit(np.zeros(rows))


def test_reference_before_fit_raises(t1_dmp):
    with pytest.raises(RuntimeError):
        ForceProfile(t1_dmp.basis_).reference(0.5)


def test_admittance_error_is_reference_minus_measurement():
    f_ref = np.array([10.0, -5.0, 1.0, 0.0])
    f_meas = np.array([4.0, 5.0, -2.0, 3.0])
    e = admittance_error(f_ref, f_meas)
    np.testing.assert_array_equal(e, [6.0, -10.0, 3.0, -3.0])
    # zero reference: the error is the opposite of what the robot exerts (eq. 14)
    np.testing.assert_array_equal(admittance_error(np.zeros(4), f_meas), -f_meas)
    assert admittance_error([1.0, 2.0, 3.0, 4.0], [0, 0, 0, 0]).dtype == np.float64
