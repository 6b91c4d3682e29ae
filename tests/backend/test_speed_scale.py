"""speed_scale: the profile's tables resampled in time for the core's load, and the schedule's duration_s
that matches the resampled run (unit tests, then one booking over HTTP on SQLite and PostgreSQL)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from backend.crud.schedules import resample, run_rows
from backend.crud.sessions import load_request
from backend.feasibility import to_bytes
from controlcore.tables import lab_table
from db.models import Profile
from tests.backend.conftest import new_patient, unique

DT = 0.01


def curve(n: int) -> np.ndarray:
    """n rows of four smooth, distinct columns (not linear, so interpolation errors would show)."""
    t = np.arange(n) * DT
    return np.column_stack([np.sin(t), np.cos(2 * t), t**2, 0.1 * t - 0.3])


@pytest.mark.parametrize(("n", "s", "rows"), [(101, 1.0, 101), (101, 0.5, 201), (1001, 0.7, 1430), (1001, 0.8, 1251)])
def test_resampled_row_count_is_round_n_minus_1_over_s_plus_1(n, s, rows):
    assert run_rows(n, s) == rows
    out = resample(curve(n), s)
    assert out.shape == (rows, 4)


@pytest.mark.parametrize("s", [0.5, 0.7, 0.93, 1.0])
def test_resampled_endpoints_equal_the_profile(s):
    y = curve(1001)
    out = resample(y, s)
    np.testing.assert_array_equal(out[0], y[0])
    np.testing.assert_array_equal(out[-1], y[-1])


def test_half_speed_puts_the_source_rows_on_even_rows_and_midpoints_between():
    y = curve(101)
    out = resample(y, 0.5)
    np.testing.assert_allclose(out[::2], y, rtol=0, atol=1e-15)
    np.testing.assert_allclose(out[101], (y[50] + y[51]) / 2, rtol=0, atol=1e-15)  # t = 50.5 dt of the source


def test_speed_1_leaves_the_table_unchanged():
    y = lab_table("T1")[:500]
    np.testing.assert_array_equal(resample(y, 1.0), y)


def test_load_request_resamples_position_and_force_at_the_same_dt():
    y = lab_table("T1")[:301]
    f = curve(301)
    profile = Profile(rows=301, dt_s=DT, position=to_bytes(y), force=to_bytes(f))
    req = load_request(profile, {"gain_adm": [0.01] * 4, "speed_scale": 0.6}, "s1-1")
    pos, force = np.array(req["profile"]), np.array(req["force"])
    assert len(pos) == len(force) == run_rows(301, 0.6) == 501
    assert req["dt_s"] == DT and req["params"] == {"gain_adm": [0.01] * 4}
    np.testing.assert_array_equal(pos[[0, -1]], y[[0, -1]])
    np.testing.assert_allclose(pos[250], y[150], rtol=0, atol=1e-12)  # 250 of 500 steps = 150 of 300
    np.testing.assert_allclose(force[250], f[150], rtol=0, atol=1e-12)


def test_the_schedule_lasts_as_long_as_the_resampled_run(server_db, therapist):
    """1001 rows at 0.7: 1430 rows, 14.29 s (not 10 s / 0.7 = 14.2857 s), which the core is loaded with."""
    text = "".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in lab_table("T1")[:1001])
    r = therapist.post("/profiles", data={"name": unique("speed-")}, files={"position": ("t1.txt", text)})
    assert r.status_code == 201, r.text
    profile = r.json()
    start = datetime(2031, 3, 1, 9, 0, tzinfo=UTC)
    body = {
        "patient_id": new_patient(therapist)["id"],
        "profile_id": profile["id"],
        "robot": unique("speed-"),
        "start": start.isoformat(),
        "params": {"gain_adm": [0.01] * 4, "speed_scale": 0.7},
    }
    r = therapist.post("/schedules", json=body)
    assert r.status_code == 201, r.text
    s = r.json()
    with server_db() as db:
        req = load_request(db.get(Profile, profile["id"]), s["params"], "s1-1")
    assert len(req["profile"]) == 1430
    assert s["duration_s"] == pytest.approx((len(req["profile"]) - 1) * DT, abs=1e-9) == pytest.approx(14.29)
    assert datetime.fromisoformat(s["end"]) - start == timedelta(seconds=14.29)
