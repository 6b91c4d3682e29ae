"""Session exports, summaries, series and patient trends over real HTTP, on SQLite and PostgreSQL.

Most sessions are stored straight into the server's database with ticks of a known synthetic trajectory
(lines made by ``controlcore.wire.log_line``), so every figure has a value worked out by hand; one session
runs on a real control core (simulated robot) and its exports are checked against the core's own log.
"""

from __future__ import annotations

import io
import itertools
import json
import math
import re
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta

import h5py
import httpx
import numpy as np
import pytest

from controlcore.sessionlog import read_log
from controlcore.wire import LOG_COLUMNS, log_line, state_message
from db.models import Session, SessionTick
from tests.backend.conftest import BACKENDS, fresh_database, new_patient, unique
from tests.backend.test_sessions import T1, Stack, lab_text

N = 1000
T0_S = 50.0
DT_S = 0.01
EVADER = (range(100, 150), range(400, 420), range(700, 710))  # 3 entries, 80 ticks: 0.8 s
SING_PIN = range(400, 405)  # 0.05 s
NO_REF = range(100)  # ticks without a reference (y_ref nan)
PARAMS = {"gain_adm": [0.01] * 4, "speed_scale": 1.0}
_day = itertools.count(1)
SLOW_S = 60.0
"""Client timeout [s] for parsing and plotting routes: the test machine may be busy with other suites."""


def synthetic_tick(i: int) -> dict:
    """Tick i of the known trajectory: x_m = 0.05 + 0.02 sin, z_m = 0.65 + 0.01 cos, θ = 0.3 sin (period
    200 ticks), ψ = 0.1 rad; y - y_ref = (0.002 on even ticks else 0, 0, 0, 0.01) from tick 100; one force
    spike (3, 4, 12) N at tick 500 (|F| 13 N), one torque spike (1, 2, 2) N·m at tick 600 (3 N·m); Ω_min
    5 deg but 1.5 deg at tick 400; det J_D 0.5 but -0.01 at tick 410."""
    a = 2 * math.pi * i / 200
    y = [0.05 + 0.02 * math.sin(a), 0.65 + 0.01 * math.cos(a), 0.3 * math.sin(a), 0.1]
    err = [0.002 if i % 2 == 0 else 0.0, 0.0, 0.0, 0.01]
    wrench = [0.0] * 6
    if i == 500:
        wrench[:3] = [3.0, 4.0, 12.0]
    if i == 600:
        wrench[3:] = [1.0, 2.0, 2.0]
    return state_message(
        t_s=T0_S + i * DT_S,
        seq=i,
        robot="genu1",
        session="synthetic",
        state="running" if i < N - 10 else "stopping",
        progress=i / N,
        phase=0.0,
        y_ref=None if i in NO_REF else [v - e for v, e in zip(y, err, strict=True)],
        y=y,
        q_ref=None if i in NO_REF else [0.6] * 4,
        q=[0.6] * 4,
        omega_deg=[5.0] * 5 + [math.nan if i < 10 else 5.0],
        omega_min_deg=1.5 if i == 400 else 5.0,
        pair=(0, 1),
        det_jd=-0.01 if i == 410 else 0.5,
        evader_active=any(i in r for r in EVADER),
        sing_pin=i in SING_PIN,
        wrench=wrench,
        f_eva=[0.0] * 4,
        f_adm=[0.1, 0.2, 0.3, 0.4],
        tau=[1.0, 2.0, 3.0, 4.0],
        period_ms=10.0,
        jitter_ms=0.0,
        overruns=0,
        fault=None,
    )


SYNTHETIC = [log_line(synthetic_tick(i), i) for i in range(N)]
COL = {c: i for i, c in enumerate(LOG_COLUMNS)}


@pytest.fixture(scope="module")
def profile(therapist) -> dict:
    r = therapist.post("/profiles", data={"name": unique("exp-")}, files={"position": ("t1.txt", lab_text(T1[:101]))})
    assert r.status_code == 201, r.text
    return r.json()


def book(therapist, patient: dict, profile: dict) -> dict:
    start = datetime(2031, 1, 1, 9, 0, tzinfo=UTC) + timedelta(days=next(_day))
    body = {"patient_id": patient["id"], "profile_id": profile["id"], "robot": "genu-x", "start": start.isoformat()}
    r = therapist.post("/schedules", json=body | {"params": PARAMS})
    assert r.status_code == 201, r.text
    return r.json()


def store_session(server_db, schedule: dict, lines: list[str], started_at: datetime, **over) -> int:
    """A session row with ``lines`` as its stored ticks, as ingestion leaves it once the log is complete."""
    with server_db() as db:
        s = Session(
            schedule_id=schedule["id"],
            robot=schedule["robot"],
            session_key=unique("stored-"),
            state="finished",
            outcome="finished",
            started_at=started_at,
            ended_at=started_at + timedelta(seconds=len(lines) * DT_S),
            ticks_stored=len(lines),
            record_complete=True,
        )
        for k, v in over.items():
            setattr(s, k, v)
        db.add(s)
        db.flush()
        db.add_all(SessionTick(session_id=s.id, seq=i, line=ln) for i, ln in enumerate(lines))
        db.commit()
        return s.id


@pytest.fixture(scope="module")
def synthetic(therapist, server_db, profile) -> dict:
    """A stored session of the synthetic trajectory, with its patient."""
    patient = new_patient(therapist)
    me = therapist.get("/auth/me").json()
    sched = book(therapist, patient, profile)
    started = datetime(2031, 6, 1, 10, 0, tzinfo=UTC)
    sid = store_session(server_db, sched, SYNTHETIC, started, created_by=me["id"], fault="none: synthetic")
    return {"id": sid, "patient": patient, "therapist": me["name"], "profile": profile, "schedule": sched}


def export(client, sid: int, fmt: str):
    r = client.get(f"/sessions/{sid}/export", params={"format": fmt}, timeout=SLOW_S)
    assert r.status_code == 200, r.text
    return r


# ---------------------------------------------------------------- summary and series
def test_summary_of_a_known_trajectory(viewer, synthetic):
    r = viewer.get(f"/sessions/{synthetic['id']}/summary", timeout=SLOW_S)
    assert r.status_code == 200, r.text
    s = r.json()
    approx = lambda v: pytest.approx(v, abs=1e-9)  # noqa: E731 - the lines hold 9 significant digits
    assert s["session_id"] == synthetic["id"] and s["ticks"] == N and s["outcome"] == "finished"
    assert s["duration_s"] == approx(N * DT_S)
    assert s["rom"] == {"xm": approx([0.03, 0.07]), "zm": approx([0.64, 0.66]), "theta": approx([-0.3, 0.3]),
                        "psi": approx([0.1, 0.1])}  # fmt: skip
    assert s["rom_range"] == approx([0.04, 0.02, 0.6, 0.0])
    assert s["force_peak_n"] == approx(13.0) and s["force_mean_n"] == approx(13.0 / N)
    assert s["torque_peak_nm"] == approx(3.0)
    assert s["evader_entries"] == 3 and s["evader_time_s"] == approx(0.8)
    assert s["sing_pin_time_s"] == approx(0.05)
    assert s["omega_min_deg_min"] == approx(1.5) and s["det_jd_min"] == approx(0.01)
    # 900 ticks with a reference, x_m off by 2 mm on half of them
    assert s["tracking_rms"] == approx([0.002 / math.sqrt(2), 0.0, 0.0, 0.01])
    assert s["tracking_max"] == approx([0.002, 0.0, 0.0, 0.01])


def test_series_keeps_each_buckets_worst_safety_value(viewer, synthetic):
    r = viewer.get(f"/sessions/{synthetic['id']}/series", params={"points": 100}, timeout=SLOW_S)
    assert r.status_code == 200, r.text
    s = r.json()
    assert len(s["t_s"]) == 100 and s["t_s"][:2] == pytest.approx([T0_S, T0_S + 10 * DT_S])
    assert min(s["omega_min_deg"]) == pytest.approx(1.5) and s["omega_min_deg"].index(min(s["omega_min_deg"])) == 40
    assert s["det_jd"][41] == pytest.approx(-0.01)  # signed, the least |det J_D| of ticks 410-419
    assert [i for i, on in enumerate(s["evader_active"]) if on] == [10, 11, 12, 13, 14, 40, 41, 70]
    assert max(s["force_n"]) == pytest.approx(13.0) and s["force_n"].index(max(s["force_n"])) == 50
    assert set(s["y"]) == set(s["y_ref"]) == {"xm", "zm", "theta", "psi"}
    assert s["y"]["psi"] == pytest.approx([0.1] * 100)
    assert s["y_ref"]["xm"][0] is None and s["y_ref"]["xm"][10] == pytest.approx(0.05 - 0.002)
    assert s["tracking_err"][0] == [None] * 4  # ticks 0-9: no reference
    assert s["tracking_err"][10] == pytest.approx([0.002, 0.0, 0.0, 0.01], abs=1e-9)
    full = viewer.get(f"/sessions/{synthetic['id']}/series", params={"points": 20_000}, timeout=SLOW_S).json()
    assert len(full["t_s"]) == N  # fewer ticks than points: every tick
    for bad in (9, 20_001):
        r = viewer.get(f"/sessions/{synthetic['id']}/series", params={"points": bad}, timeout=SLOW_S)
        assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith("points:"), r.text


# ---------------------------------------------------------------- exports
def test_csv_export_is_every_stored_line_under_the_log_header(viewer, synthetic):
    r = export(viewer, synthetic["id"], "csv")
    assert r.headers["content-type"].startswith("text/csv")
    assert r.headers["content-disposition"] == f'attachment; filename="genu-session-{synthetic["id"]}.csv"'
    lines = r.text.splitlines()
    assert lines[0].split(",") == ["t_from_start_s", "time_utc", *LOG_COLUMNS]
    assert [ln.split(",", 2)[2] for ln in lines[1:]] == SYNTHETIC and len(lines) == N + 1
    assert float(lines[1 + 500].split(",")[2 + COL["wrench_fz"]]) == 12.0
    # time from 0 and the absolute time beside the core's own clock
    t0 = float(SYNTHETIC[0].split(",")[COL["t_s"]])
    first, later = lines[1].split(","), lines[1 + 500].split(",")
    assert first[0] == "0.000" and float(later[0]) == pytest.approx(float(later[2 + COL["t_s"]]) - t0, abs=1e-3)
    started = datetime.fromisoformat(viewer.get(f"/sessions/{synthetic['id']}").json()["started_at"])
    assert datetime.fromisoformat(first[1]) == started.replace(microsecond=started.microsecond // 1000 * 1000)
    assert datetime.fromisoformat(later[1]) - datetime.fromisoformat(first[1]) == pytest.approx(
        timedelta(seconds=float(later[0])), abs=timedelta(milliseconds=2)
    )


def test_json_export_has_numbers_nulls_and_the_session(viewer, synthetic):
    r = export(viewer, synthetic["id"], "json")
    assert r.headers["content-type"] == "application/json"
    assert r.headers["content-disposition"].endswith(f'filename="genu-session-{synthetic["id"]}.json"')
    doc = json.loads(r.content)
    meta = doc["session"]
    assert meta["session_id"] == synthetic["id"] and meta["patient_code"] == synthetic["patient"]["code"]
    assert meta["profile_name"] == synthetic["profile"]["name"] and meta["profile_version"] == 1
    assert meta["therapist"] == synthetic["therapist"] and meta["outcome"] == "finished"
    assert meta["fault"] == "none: synthetic" and meta["schema_version"] == 1 and meta["ticks"] == N
    assert meta["record_complete"] is True and meta["record_note"] is None
    assert datetime.fromisoformat(meta["started_at"]) == datetime(2031, 6, 1, 10, 0, tzinfo=UTC)
    assert doc["columns"] == LOG_COLUMNS and len(doc["rows"]) == N
    row = doc["rows"][500]
    assert row[COL["seq"]] == 500 and isinstance(row[COL["seq"]], int)
    assert row[COL["state"]] == "running" and doc["rows"][-1][COL["state"]] == "stopping"
    assert row[COL["wrench_fx"] : COL["wrench_fz"] + 1] == [3, 4, 12]
    assert row[COL["t_s"]] == pytest.approx(T0_S + 500 * DT_S) and row[COL["pair_j"]] == 2
    assert doc["rows"][0][COL["y_ref_xm"]] is None and doc["rows"][0][COL["omega_34_deg"]] is None
    assert doc["rows"][100][COL["y_ref_psi"]] == pytest.approx(0.09)


def test_hdf5_export_has_typed_datasets_with_units_and_the_session_as_root_attributes(viewer, synthetic):
    r = export(viewer, synthetic["id"], "hdf5")
    assert r.headers["content-type"] == "application/x-hdf5"
    assert r.headers["content-disposition"].endswith(f'filename="genu-session-{synthetic["id"]}.h5"')
    with h5py.File(io.BytesIO(r.content), "r") as f:
        assert f.attrs["session_id"] == synthetic["id"] and f.attrs["patient_code"] == synthetic["patient"]["code"]
        assert f.attrs["outcome"] == "finished" and f.attrs["profile_name"] == synthetic["profile"]["name"]
        assert "ended_at" in f.attrs and f.attrs["schema_version"] == 1
        expect = {
            "t_s": ((N,), np.float64, "s"),
            "y": ((N, 4), np.float64, "m, m, rad, rad"),
            "y_ref": ((N, 4), np.float64, "m, m, rad, rad"),
            "q": ((N, 4), np.float64, "m"),
            "omega_deg": ((N, 6), np.float64, "deg"),
            "omega_min_deg": ((N,), np.float64, "deg"),
            "pair": ((N, 2), np.int8, "1"),
            "evader_active": ((N,), np.bool_, "1"),
            "sing_pin": ((N,), np.bool_, "1"),
            "wrench": ((N, 6), np.float64, "N, N, N, N·m, N·m, N·m"),
            "f_adm": ((N, 4), np.float64, "N"),
            "tau": ((N, 4), np.float64, "N"),
        }
        for name, (shape, dtype, units) in expect.items():
            ds = f[name]
            assert (ds.shape, ds.dtype, ds.attrs["units"]) == (shape, np.dtype(dtype), units), name
        assert f["state"].dtype.kind == "S" and f["state"].shape == (N,) and f["state"][0] == b"running"
        assert list(f["wrench"][500]) == [3.0, 4.0, 12.0, 0.0, 0.0, 0.0]
        assert list(f["y"].attrs["columns"]) == ["y_xm", "y_zm", "y_theta", "y_psi"]
        assert list(f["pair"][0]) == [1, 2] and int(f["evader_active"][()].sum()) == 80
        assert np.isnan(f["y_ref"][0]).all() and f["tau"][7, 3] == 4.0


def test_report_is_one_self_contained_page_with_four_plots(viewer, synthetic):
    r = export(viewer, synthetic["id"], "report")
    assert r.headers["content-type"].startswith("text/html")
    assert r.headers["content-disposition"].endswith(f'filename="genu-session-{synthetic["id"]}.html"')
    page = r.text
    assert synthetic["patient"]["code"] in page and synthetic["therapist"] in page
    assert synthetic["profile"]["name"] in page and "none: synthetic" in page
    assert "<th>record</th><td>complete</td>" in page
    assert page.count("<svg") == 4 and page.count("</svg>") == 4
    for external in ("<script", "<link", "<img", 'src="', "@import", "url(http"):
        assert external not in page, external
    assert "<td>13.0</td>" in page and "<td>1.5</td>" in page  # force peak [N], least Omega_min [deg]
    # the therapist's units: lengths in mm, angles in deg, times in UTC to the second
    assert "range of motion [min, max] (mm, mm, deg, deg)" in page and "(m, m, rad, rad)" not in page
    s = viewer.get(f"/sessions/{synthetic['id']}/summary").json()
    lo, hi = s["rom"]["xm"]
    assert f"xm {lo * 1000:.1f}, {hi * 1000:.1f}" in page, page[page.find("range of motion") :][:300]
    assert re.search(r"<th>started</th><td>\d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC</td>", page)


def test_a_session_without_ticks_gives_nulls_and_empty_exports(viewer, therapist, server_db, profile):
    sched = book(therapist, new_patient(therapist), profile)
    when = datetime(2031, 7, 1, tzinfo=UTC)
    over = {"outcome": "interrupted", "state": "interrupted", "record_complete": False, "record_note": "core restarted"}
    sid = store_session(server_db, sched, [], when, **over)
    s = viewer.get(f"/sessions/{sid}/summary", timeout=SLOW_S).json()
    assert s["ticks"] == 0 and s["outcome"] == "interrupted"
    assert all(v is None for k, v in s.items() if k not in ("session_id", "ticks", "outcome")), s
    assert viewer.get(f"/sessions/{sid}/series", timeout=SLOW_S).json()["t_s"] == []
    assert export(viewer, sid, "csv").text == ",".join(["t_from_start_s", "time_utc", *LOG_COLUMNS]) + "\n"
    assert json.loads(export(viewer, sid, "json").content)["rows"] == []
    with h5py.File(io.BytesIO(export(viewer, sid, "hdf5").content), "r") as f:
        assert f["y"].shape == (0, 4) and f["state"].shape == (0,)
    page = export(viewer, sid, "report").text
    assert page.count("<svg") == 4 and "<td>incomplete: core restarted</td>" in page


# ---------------------------------------------------------------- trends, errors, roles
def test_trends_list_the_patients_sessions_oldest_first(viewer, therapist, server_db, profile):
    patient = new_patient(therapist)
    late, early = book(therapist, patient, profile), book(therapist, patient, profile)
    first = datetime(2031, 3, 1, 9, 0, tzinfo=UTC)
    newer = store_session(server_db, late, SYNTHETIC[:300], first + timedelta(days=7))  # stored first
    older = store_session(server_db, early, SYNTHETIC, first)
    store_session(server_db, book(therapist, new_patient(therapist), profile), SYNTHETIC[:10], first)  # not theirs
    r = viewer.get(f"/patients/{patient['id']}/trends", timeout=SLOW_S)
    assert r.status_code == 200, r.text
    t = r.json()
    assert t["patient_id"] == patient["id"]
    assert [s["session_id"] for s in t["sessions"]] == [older, newer]
    assert [s["ticks"] for s in t["sessions"]] == [N, 300]
    assert datetime.fromisoformat(t["sessions"][0]["started_at"]) == first
    assert t["sessions"][0]["force_peak_n"] == pytest.approx(13.0) and t["sessions"][1]["force_peak_n"] == 0.0
    assert t["sessions"][1]["evader_entries"] == 1  # ticks 100-149 only
    lonely = new_patient(therapist)
    assert viewer.get(f"/patients/{lonely['id']}/trends", timeout=SLOW_S).json() == {
        "patient_id": lonely["id"],
        "sessions": [],
    }


def test_unknown_sessions_and_patients_are_404_naming_the_id(viewer):
    for path, params in (
        ("/sessions/987654/export", {"format": "csv"}),
        ("/sessions/987654/export", {"format": "report"}),
        ("/sessions/987654/summary", {}),
        ("/sessions/987654/series", {}),
    ):
        r = viewer.get(path, params=params)
        assert r.status_code == 404 and r.json()["detail"] == "session 987654: not found", (path, r.text)
    r = viewer.get("/patients/987654/trends")
    assert r.status_code == 404 and r.json()["detail"] == "patient 987654: not found"


def test_format_is_checked_and_every_role_may_read_but_not_anonymously(server, admin, therapist, synthetic):
    sid = synthetic["id"]
    for bad in ({"format": "xlsx"}, {}):
        r = therapist.get(f"/sessions/{sid}/export", params=bad)
        assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith("format:"), r.text
    for client in (admin, therapist):
        assert client.get(f"/sessions/{sid}/export", params={"format": "csv"}).status_code == 200
        assert client.get(f"/sessions/{sid}/summary", timeout=SLOW_S).status_code == 200
    for path in (f"/sessions/{sid}/export?format=csv", f"/sessions/{sid}/summary", f"/sessions/{sid}/series",
                 f"/patients/{synthetic['patient']['id']}/trends"):  # fmt: skip
        assert httpx.get(f"{server.url}/api/v1{path}").status_code == 401, path


# ---------------------------------------------------------------- a real session on a real core
@pytest.fixture(scope="module", params=BACKENDS)
def stack(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """A simulated robot's control core and ``genu api`` over Zenoh (tests/backend/test_sessions.py)."""
    tmp = tmp_path_factory.mktemp("stack")
    for url in fresh_database(request.param, tmp):
        s = Stack(tmp, url)
        try:
            yield s
        finally:
            s.close()


def test_a_real_session_exports_what_the_core_logged(stack):
    sched = stack.schedule(T1[0:300])
    r = stack.therapist.post("/sessions", json={"schedule_id": sched["id"]})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    done = stack.wait_session(sid, lambda x: x["outcome"] is not None)
    assert done["outcome"] == "finished"
    core_log = read_log(stack.log_dir / f"{done['session_key']}.csv")
    n = len(core_log.rows)
    assert core_log.complete and n == done["ticks_stored"] > 250

    csv_lines = export(stack.therapist, sid, "csv").text.splitlines()
    assert csv_lines[0].split(",")[2:] == core_log.columns
    assert [ln.split(",")[2:] for ln in csv_lines[1:]] == core_log.rows

    doc = json.loads(export(stack.therapist, sid, "json").content)
    assert len(doc["rows"]) == n and doc["session"]["session_key"] == done["session_key"]
    for k in (0, n // 2, n - 1):
        for cell, text in zip(doc["rows"][k], core_log.rows[k], strict=True):
            if text in ("nan", "inf", "-inf"):
                assert cell is None
            elif isinstance(cell, str):
                assert cell == text
            else:
                assert cell == float(text)

    with h5py.File(io.BytesIO(export(stack.therapist, sid, "hdf5").content), "r") as f:
        assert f["y"].shape == (n, 4) and f["wrench"].shape == (n, 6) and f["state"].shape == (n,)
        y_cols = [COL[f"y_{d}"] for d in ("xm", "zm", "theta", "psi")]
        assert np.array_equal(f["y"][()], np.array([[float(row[c]) for c in y_cols] for row in core_log.rows]))
        assert f["state"][-1].decode() == core_log.rows[-1][COL["state"]]
        assert f.attrs["session_key"] == done["session_key"] and f.attrs["outcome"] == "finished"

    summary = stack.therapist.get(f"/sessions/{sid}/summary", timeout=SLOW_S).json()
    t = [float(row[COL["t_s"]]) for row in core_log.rows]
    assert summary["ticks"] == n and summary["duration_s"] == pytest.approx(t[-1] - t[0] + DT_S, abs=1e-6)
    y_xm = [float(row[COL["y_xm"]]) for row in core_log.rows]
    assert summary["rom"]["xm"] == pytest.approx([min(y_xm), max(y_xm)])
    assert summary["tracking_rms"][0] is not None and summary["tracking_rms"][0] < 0.01  # tracks within 1 cm

    patient = stack.therapist.get(f"/patients/{sched['patient_id']}").json()
    page = export(stack.therapist, sid, "report").text
    assert patient["code"] in page and page.count("<svg") == 4
    trends = stack.therapist.get(f"/patients/{sched['patient_id']}/trends", timeout=SLOW_S).json()
    assert [s["session_id"] for s in trends["sessions"]] == [sid] and trends["sessions"][0] == {
        **summary,
        "started_at": trends["sessions"][0]["started_at"],
    }
