"""Motion limits of an exercise table (controlcore.motion_limits): the lab's four tables pass with margin; a
one-row jump, a table too fast in any DOF, one the DMP could only follow by lurching, an unusable period and a
table under 1 s are refused naming the row and the figure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controlcore import kinematics
from controlcore import motion_limits as ml
from controlcore.kinematics import LAB_START_POSE, forward_kinematics_table
from controlcore.profiles import FORCE_COLUMNS
from controlcore.tables import read_table

DT = 0.01
Y0 = np.array(LAB_START_POSE)


T2_POSE = np.array([0.0488, 0.7291, 0.0726, -0.024])  # the lab's T2 pose: 20 cm further in xm is still in reach


def still(seconds: float, pose: np.ndarray = Y0) -> np.ndarray:
    return np.tile(pose, (round(seconds / DT) + 1, 1))


def jump_table() -> np.ndarray:
    """3 s at T2's pose with a 20 cm jump in xm from row 150 to row 151 (both within the robot's limits)."""
    y = still(3.0, T2_POSE)
    y[150:, 0] += 0.2
    return y


def test_the_lab_s_tables_pass_with_margin(lab_dir):
    t1 = read_table(lab_dir / "ref_cart_TRR15_CF1_VS1.txt")
    raw = np.abs(np.diff(t1, 2, axis=0)).max(axis=0) / DT**2
    assert raw[1] == pytest.approx(2.0, rel=0.01) and math.degrees(raw[3]) == pytest.approx(200.0, rel=0.01)
    r = ml.check_motion(t1, DT)
    limits = ml.DEFAULT_LIMITS.speeds
    assert np.all(np.array(r.peak_speed) <= 0.41 * limits)  # 20 mm/s and 2 deg/s
    assert 0.05 < r.peak_accel_m_per_s2 <= 0.08  # the DMP's reproduction, against 2 m/s² raw
    # the same trajectory in actuator lengths: back to poses by FK, the same verdict and figures
    q = read_table(lab_dir / "ref_qinde_TRR15_CF1_VS1.txt", columns=("q13", "q23", "q33", "q42"))
    rq = ml.check_motion(forward_kinematics_table(q, t1[0]), DT)
    assert rq.peak_accel_m_per_s2 == pytest.approx(r.peak_accel_m_per_s2, rel=0.02)
    t2 = read_table(lab_dir / "ref_cart_TE0_CF1_VFS1.txt")
    assert ml.check_motion(t2, DT) == ml.MotionReport((0.0, 0.0, 0.0, 0.0), 0.0)
    force = read_table(lab_dir / "ref_Fent_TE0_CF1_VFS1.txt", columns=FORCE_COLUMNS)
    assert len(force) == len(t2)  # T2's force reference moves nothing: its rows only match T2's
    for table in (t1, t2):
        ml.check_duration(len(table), DT)
        assert ml.check_period(DT) is False


def test_a_20_cm_jump_in_one_row_is_refused_naming_the_row_and_the_speed():
    y = jump_table()
    assert kinematics.within_limits(y).all()
    with pytest.raises(ml.SpeedLimitError) as exc:
        ml.check_motion(y, DT)
    assert str(exc.value) == (
        "row 151: xm moves at 4000.0 mm/s over 50 ms (rows 146-151), above its limit of 50.0 mm/s"
    )
    assert (exc.value.row, exc.value.dof, exc.value.speed) == (151, "xm", pytest.approx(4.0))
    assert isinstance(exc.value, ValueError)


def test_motion_capture_noise_is_not_a_speed():
    rng = np.random.default_rng(7)
    y = still(5.0)
    y[:, :2] += rng.normal(scale=0.3e-3, size=(len(y), 2))  # 0.3 mm rms on a recorded pose
    y[:, 2:] += rng.normal(scale=math.radians(0.05), size=(len(y), 2))
    one_row = np.abs(np.diff(y, axis=0)).max(axis=0) / DT
    assert np.all(one_row > ml.DEFAULT_LIMITS.speeds)  # judged row to row, every DOF would be refused
    ml.check_motion(y, DT)


@pytest.mark.parametrize(
    ("dof", "speed", "text"),
    [
        (1, 0.051, "zm moves at 51.0 mm/s over 50 ms"),
        (2, math.radians(21.0), "theta moves at 21.0 deg/s over 50 ms"),
        (3, -math.radians(20.5), "psi moves at 20.5 deg/s over 50 ms"),
    ],
)
def test_each_dof_has_its_limit_in_its_unit(dof, speed, text):
    y = still(4.0)
    t = np.arange(len(y)) * DT  # at rest 1 s, 0.5 s at speed, held, and back: the table ends where it starts
    ramp = (np.clip(t - 1.0, 0.0, 0.5) - np.clip(t - 2.5, 0.0, 0.5)) * speed
    y[:, dof] += ramp
    with pytest.raises(ml.SpeedLimitError, match=text) as exc:
        ml.check_motion(y, DT)
    assert exc.value.row == 106  # the first 50 ms window wholly in the ramp ends at row 106
    y[:, dof] = Y0[dof] + ramp * 0.99 * ml.DEFAULT_LIMITS.speeds[dof] / abs(speed)  # just under
    ml.check_motion(y, DT)


def test_acceleration_is_judged_on_the_dmp_s_reproduction():
    # speed steps at the limit within one row, both ways: accepted (what the lab's tables do)
    t = np.arange(601) * DT
    v = 0.0499
    x = np.piecewise(t, [t < 0.5, (t >= 0.5) & (t < 3), (t >= 3) & (t < 5.5), t >= 5.5], [0, lambda s: v * (s - 0.5),
                     lambda s: v * 2.5 - v * (s - 3), 0])  # fmt: skip
    y = np.tile(Y0, (len(t), 1))
    y[:, 1] += x
    r = ml.check_motion(y, DT)
    assert 0.2 < r.peak_accel_m_per_s2 < 0.35
    # a table that starts already moving at 50 mm/s: the DMP starts at rest and lurches after it
    y = np.tile(Y0, (len(t), 1))
    y[:, 0] += v * t
    with pytest.raises(ml.AccelerationLimitError) as exc:
        ml.check_motion(y, DT)
    assert exc.value.row == 2 and exc.value.accel_m_per_s2 > 2.0
    assert "as the DMP reproduces the table, above the bound of 2 m/s²" in str(exc.value)
    # a lower bound refuses the reversal
    with pytest.raises(ml.AccelerationLimitError, match=r"actuator \d would accelerate at 0\.\d\d m/s²"):
        y2 = np.tile(Y0, (len(t), 1))
        y2[:, 1] += x
        ml.check_motion(y2, DT, ml.MotionLimits(accel_actuator_m_per_s2=0.1))


@pytest.mark.parametrize("dt", [1e-300, 0.0, -0.01, math.nan, math.inf, 1.0, 0.0005])
def test_a_period_no_recording_has_is_refused(dt):
    with pytest.raises(ml.PeriodError, match=r"is not a usable period: the core runs one row every 10 ms"):
        ml.check_period(dt)


def test_another_period_is_resampled_to_the_core_s():
    assert ml.check_period(0.01) is False and ml.check_period(1 / 120) is True
    src = np.column_stack([np.arange(61) * 0.02, np.zeros(61), np.arange(61) * 0.5, np.ones(61)])  # 1.2 s at 20 ms
    out = ml.resample_to_period(src, 0.02)
    assert out.shape == (121, 4)
    np.testing.assert_allclose(out[:, 0], np.arange(121) * 0.01, atol=1e-12)  # the time column's own values
    np.testing.assert_array_equal(out[[0, -1]], src[[0, -1]])
    mocap = ml.resample_to_period(np.zeros((601, 4)), 1 / 120)  # 5 s recorded at 120 Hz
    assert len(mocap) == 501


def test_a_table_under_one_second_is_refused():
    ml.check_duration(101, DT)
    with pytest.raises(ml.DurationError, match=r"lasts 0\.99 s \(100 rows at 10 ms\): .* at least 1 s \(101 rows\)"):
        ml.check_duration(100, DT)


def test_limits_must_be_positive():
    with pytest.raises(ValueError, match="speed_theta_rad_per_s"):
        ml.MotionLimits(speed_theta_rad_per_s=0.0)


def test_the_core_refuses_at_load_what_the_upload_would(tmp_path):
    from tests.test_service import Core

    core = Core(tmp_path, y0=T2_POSE)
    try:
        r = core.cmd("load", {"session": "s-jump", "profile": jump_table().tolist()})
        assert r["ok"] is False and r["state"] == "idle", r
        assert r["reason"] == (
            "refused: row 151: xm moves at 4000.0 mm/s over 50 ms (rows 146-151), above its limit of 50.0 mm/s"
        )
        assert core.cmd("start")["ok"] is False  # nothing was loaded
        assert core.cmd("load", {"session": "s-still", "profile": still(3.0, T2_POSE).tolist()})["ok"] is True
    finally:
        core.close()
