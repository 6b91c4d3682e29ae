"""Exercise profiles over real HTTP (uvicorn on 127.0.0.1), on SQLite and PostgreSQL: the lab's tables, CSV,
every refused input (with nothing written), versioning, immutability, tables and plot series."""

from __future__ import annotations

import time

import httpx
import pytest

from tests.backend.conftest import new_patient, unique

T2 = "ref_cart_TE0_CF1_VFS1.txt"
T2_FORCE = "ref_Fent_TE0_CF1_VFS1.txt"
T1 = "ref_cart_TRR15_CF1_VS1.txt"
POSE = "0.048800 0.729100 0.072600 -0.024000\n"
LONG = POSE * 101  # the shortest exercise: 1 s at 10 ms per row


def upload(
    client: httpx.Client, position: bytes | str | None, force: bytes | str | None = None, **form
) -> httpx.Response:
    files = {}
    if position is not None:
        files["position"] = ("position.txt", position.encode() if isinstance(position, str) else position)
    if force is not None:
        files["force"] = ("force.txt", force.encode() if isinstance(force, str) else force)
    data = {"name": unique("ex-")} | {k: str(v) for k, v in form.items()}
    return client.post("/profiles", data=data, files=files, timeout=30.0)


def counts(admin: httpx.Client) -> tuple[int, int]:
    profiles = admin.get("/profiles", params={"limit": 1}).json()["count"]
    audits = admin.get("/audit", params={"entity": "profile", "limit": 1}).json()["count"]
    return profiles, audits


def test_lab_t2_upload_reports_feasibility(therapist, lab_dir):
    r = upload(therapist, (lab_dir / T2).read_bytes(), name=unique("T2-"))
    assert r.status_code == 201, r.text
    p = r.json()
    assert (p["rows"], p["dt_s"], p["version"], p["has_force"]) == (8001, 0.01, 1, False)
    assert p["duration_s"] == pytest.approx(80.0)
    f = p["feasibility"]
    assert set(f) == {
        "ok",
        "verdict",
        "within_limits",
        "omega_min_deg",
        "det_jd_min",
        "singular_rows",
        "singular_s",
        "max_speed",
        "problems",
        "predicted",
        "motion",
        "notes",
    }
    assert f["ok"] is True and f["within_limits"] is True and f["singular_rows"] == [] and f["problems"] == []
    assert f["verdict"] == "clear" and f["singular_s"] == [] and f["predicted"] is None
    assert f["omega_min_deg"] > 2.0 and f["det_jd_min"] > 0.015
    assert f["max_speed"] == [0.0, 0.0, 0.0, 0.0]  # a static pose
    assert f["motion"]["peak_speed_50ms"] == [0.0] * 4 and f["motion"]["peak_accel_m_per_s2"] == 0.0
    assert f["notes"] == []


def test_lab_t2_with_its_force_table(therapist, viewer, lab_dir):
    r = upload(therapist, (lab_dir / T2).read_bytes(), (lab_dir / T2_FORCE).read_bytes())
    assert r.status_code == 201, r.text
    pid = r.json()["id"]
    assert r.json()["has_force"] is True
    t = viewer.get(f"/profiles/{pid}/table", params={"kind": "force"}).json()
    assert t["columns"] == ["f_xm", "f_zm", "m_theta", "m_psi"] and len(t["rows"]) == 8001
    pos = viewer.get(f"/profiles/{pid}/table").json()
    assert pos["kind"] == "position" and pos["rows"][0] == [0.0488, 0.7291, 0.0726, -0.024]
    plot = viewer.get(f"/profiles/{pid}/plot").json()
    # 8001 rows, cut to 889 buckets of 9 rows, two points each (backend.plot_points)
    assert len(plot["t"]) == len(plot["psi"]) == len(plot["omega_min_deg"]) == len(plot["force"]["f_xm"]) == 1778
    assert max(plot["force"]["f_xm"]) == max(r[0] for r in t["rows"])  # the extremes are kept
    assert plot["t"][-1] == pytest.approx(80.0) and set(plot["force"]) == {"f_xm", "f_zm", "m_theta", "m_psi"}


def test_lab_t1_has_a_singular_stretch_so_ok_is_false(therapist, viewer, lab_dir):
    r = upload(therapist, (lab_dir / T1).read_bytes())
    assert r.status_code == 201, r.text
    f = r.json()["feasibility"]
    assert f["within_limits"] is True and f["ok"] is False
    assert f["singular_rows"] == [[1441, 3615]] and f["omega_min_deg"] < 2.0
    # the robot runs it: within every limit, the evader steers through the stretch (rows 1441-3615 at 0.01 s)
    assert f["verdict"] == "evasion" and f["singular_s"] == [[pytest.approx(14.40), pytest.approx(36.14)]]
    assert "near a singularity" in f["problems"][0] and "1441-3615" in f["problems"][0]
    assert all(0 < v < 0.05 for v in f["max_speed"])
    plot = viewer.get(f"/profiles/{r.json()['id']}/plot").json()
    assert plot["singular_rows"] == [[1441, 3615]] and plot["force"] is None
    stretch = [om for t, om in zip(plot["t"], plot["omega_min_deg"], strict=True) if 14.40 <= t <= 36.14]
    assert min(stretch) == pytest.approx(f["omega_min_deg"])  # the dip is kept, in its stretch


def test_outside_the_limits_is_stored_with_ok_false(therapist):
    r = upload(therapist, "0.0388 0.4 0.11 0.06\n" * 101)
    assert r.status_code == 201, r.text
    f = r.json()["feasibility"]
    assert f["ok"] is False and f["within_limits"] is False
    assert f["problems"][0].startswith("101 row(s) outside the limits, first row 1: q13")


def test_csv_with_a_header_and_time_column_at_another_period_is_resampled_and_says_so(therapist, viewer):
    csv = "t,xm,zm,theta,psi\n" + "".join(
        f"{k * 0.02:.2f},0.0488,0.7291,0.0726,{-0.024 + k * 1e-4}\n" for k in range(51)
    )
    r = upload(therapist, csv, dt_s=0.02)
    assert r.status_code == 201, r.text
    p = r.json()
    assert (p["rows"], p["dt_s"]) == (101, 0.01) and p["duration_s"] == pytest.approx(1.0)
    assert p["feasibility"]["notes"] == ["resampled from 20 ms to the core's 10 ms per row: 51 rows became 101"]
    assert p["feasibility"]["max_speed"][3] == pytest.approx(0.005)
    rows = viewer.get(f"/profiles/{p['id']}/table").json()["rows"]
    assert rows[1][3] == pytest.approx(-0.024 + 0.5e-4) and rows[-1][3] == pytest.approx(-0.024 + 50e-4)


def test_same_name_makes_the_next_version_and_list_filters_by_name(therapist, viewer):
    name = unique("same-")
    versions = [upload(therapist, LONG, name=name).json()["version"] for _ in range(3)]
    assert versions == [1, 2, 3]
    listed = viewer.get("/profiles", params={"name": name}).json()
    assert listed["count"] == 3 and [p["version"] for p in listed["data"]] == [1, 2, 3]


def test_profiles_are_immutable(therapist, admin):
    """No PATCH nor PUT (DELETE retires: test_a_retired_profile_leaves_lists_and_booking_but_stays_readable)."""
    pid = upload(therapist, LONG).json()["id"]
    for method in ("PATCH", "PUT"):
        assert therapist.request(method, f"/profiles/{pid}", json={"rows": 1}).status_code == 405


def test_a_description_read_again_or_listed_is_the_upload_s_and_new_versions_are_listed(therapist, viewer):
    # descriptions are cached once read (backend.profile_cache): what is served again must be what was stored
    name = unique("cache-")
    first = upload(therapist, LONG, name=name).json()
    for _ in range(2):
        assert viewer.get(f"/profiles/{first['id']}").json() == first
        assert viewer.get("/profiles", params={"name": name}).json() == {"data": [first], "count": 1}
    second = upload(therapist, LONG + POSE, name=name).json()
    assert viewer.get("/profiles", params={"name": name}).json() == {"data": [first, second], "count": 2}
    assert viewer.get(f"/profiles/{second['id']}").json() == second
    assert viewer.get(f"/profiles/{second['id'] + 1000}").status_code == 404


JUMP_MESSAGE = "position row 151: xm moves at 4000.0 mm/s over 50 ms (rows 146-151), above its limit of 50.0 mm/s"


def jump_table() -> str:
    """3 s at T2's pose with a 20 cm jump in xm between rows 150 and 151 (every row within the robot's limits)."""
    return POSE * 150 + "0.248800 0.729100 0.072600 -0.024000\n" * 151


def _bad_inputs(lab_dir) -> list[tuple[dict, int, str, str]]:
    """(upload kwargs, status, field, start of the message)."""
    t2 = (lab_dir / T2).read_text()
    return [
        ({"position": "0.0488 0.7291 0.0726\n"}, 422, "position", "position row 1 has 3 columns, expected 4"),
        ({"position": POSE + "1 2 3 4 5\n"}, 422, "position", "position row 2 has 5 columns"),
        ({"position": "xm,zm,theta\n0.04,0.72,0.07\n"}, 422, "position", "position has no column 'psi'"),
        ({"position": POSE + "0.0488 abc 0.07 0.0\n"}, 422, "position", "position row 2 column zm is not a number"),
        ({"position": POSE + "0.0488 0.72 nan 0.0\n"}, 422, "position", "position row 2 column theta is not finite"),
        ({"position": "0.0488 0.72 0.07 inf\n"}, 422, "position", "position row 1 column psi is not finite"),
        ({"position": ""}, 422, "position", "position is empty"),
        ({"position": "\n\n  \n"}, 422, "position", "position is empty"),
        ({"position": b"\xff\xfe\x00garbage\x80"}, 422, "position", "position is not UTF-8 text"),
        ({"position": b"\x00" * (10 * 1024 * 1024)}, 413, "position", "position: larger than 8 MB"),
        ({"position": POSE, "force": b"x" * (9 * 1024 * 1024)}, 413, "force", "force: larger than 8 MB"),
        (
            {"position": "t,xm,zm,theta,psi\n0,0.0488,0.7291,0.0726,0\n0.02,0.0488,0.7291,0.0726,0\n"},
            422,
            "position",
            "position row 3 column time steps by 0.02 s where the period is 0.01 s",
        ),
        ({"position": "0.0488 0.7291 0.0726 4.2\n"}, 422, "position", "position column psi looks like degrees"),
        ({"position": POSE + "0.0488 0.7291 12.0 0.0\n"}, 422, "position", "position column theta looks like degrees"),
        ({"position": POSE + "0.0488 -0.2 0.07 0.0\n"}, 422, "position", "position row 2: pose has no inverse kin"),
        (
            {"position": "0.0488 0.7 1.6 0.0\n"},
            422,
            "position",
            "position row 1: pose has no inverse kinematics: |theta|",
        ),
        ({"position": POSE * 3, "force": "0 0 0 0\n" * 2}, 422, "force", "force has 2 rows, position has 3"),
        ({"position": POSE, "force": "0 0 0\n"}, 422, "force", "force row 1 has 3 columns"),
        ({"position": POSE, "force": "0 0 x 0\n"}, 422, "force", "force row 1 column m_theta is not a number"),
        ({"position": POSE, "force": ""}, 422, "force", "force is empty"),
        ({"position": None}, 422, "position", "position: Field required"),
        ({"position": POSE, "dt_s": 0}, 422, "dt_s", "dt_s: Input should be greater than 0"),
        ({"position": POSE, "dt_s": "abc"}, 422, "dt_s", "dt_s: Input should be a valid number"),
        ({"position": POSE, "name": ""}, 422, "name", "name: Field required"),
        ({"position": POSE, "name": " x"}, 422, "name", "name: String should match pattern"),
        ({"position": POSE, "patient_id": 424242}, 422, "patient_id", "patient_id: no patient 424242"),
        ({"position": t2 + "0.0488 0.7291 0.0726\n"}, 422, "position", "position row 8002 has 3 columns"),
        ({"position": POSE * 100}, 422, "position", "position: the table lasts 0.99 s (100 rows at 10 ms)"),
        ({"position": LONG, "dt_s": 1e-300}, 422, "dt_s", "dt_s: dt_s 1e-300 s is not a usable period"),
        ({"position": LONG, "dt_s": 0.5}, 422, "dt_s", "dt_s: dt_s 0.5 s is not a usable period"),
        ({"position": jump_table()}, 422, "position", JUMP_MESSAGE),
    ]


def test_every_bad_input_is_refused_naming_the_field_and_nothing_is_written(therapist, admin, lab_dir):
    before = counts(admin)
    for kwargs, code, field, msg in _bad_inputs(lab_dir):
        kwargs = dict(kwargs)
        r = upload(therapist, kwargs.pop("position"), kwargs.pop("force", None), **kwargs)
        assert r.status_code == code, (kwargs, r.text)
        detail = r.json()["detail"]
        if code == 413:
            assert detail.startswith(msg), detail
        else:
            assert detail[0]["msg"].startswith(msg), (msg, detail)
            assert detail[0]["loc"][-1] == field
    assert counts(admin) == before


def test_profile_for_a_patient_and_filter(therapist, viewer):
    patient = new_patient(therapist)
    r = upload(therapist, LONG, patient_id=patient["id"])
    assert r.status_code == 201 and r.json()["patient_id"] == patient["id"]
    listed = viewer.get("/profiles", params={"patient_id": patient["id"]}).json()
    assert [p["id"] for p in listed["data"]] == [r.json()["id"]]


def test_upload_is_audited(therapist, admin):
    pid = upload(therapist, LONG, name=unique("aud-")).json()["id"]
    entries = admin.get("/audit", params={"entity": "profile", "entity_id": pid}).json()["data"]
    assert len(entries) == 1 and entries[0]["action"] == "create"
    assert entries[0]["after"]["rows"] == 101 and entries[0]["after"]["version"] == 1


def test_roles_and_not_found(server, therapist, viewer):
    assert upload(viewer, POSE).status_code == 403
    assert httpx.post(f"{server.url}/api/v1/profiles", data={"name": "x"}).status_code == 401
    assert viewer.get("/profiles/999999").json()["detail"] == "profile 999999: not found"
    pid = upload(therapist, LONG).json()["id"]
    assert viewer.get(f"/profiles/{pid}").json()["feasibility"]["ok"] is True
    r = viewer.get(f"/profiles/{pid}/table", params={"kind": "force"})
    assert r.status_code == 404 and r.json()["detail"] == f"force table of profile {pid}: not found"
    r = viewer.get(f"/profiles/{pid}/table", params={"kind": "speed"})
    assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith("kind:")


def test_a_retired_profile_leaves_lists_and_booking_but_stays_readable(therapist, viewer, admin, lab_dir):
    name = unique("retire-")
    pid = upload(therapist, (lab_dir / T2).read_bytes(), name=name).json()["id"]
    assert [p["id"] for p in viewer.get("/profiles", params={"name": name}).json()["data"]] == [pid]
    assert viewer.delete(f"/profiles/{pid}").status_code == 403
    r = therapist.delete(f"/profiles/{pid}")
    assert r.status_code == 200 and r.json()["retired_at"] is not None, r.text
    assert viewer.get("/profiles", params={"name": name}).json()["count"] == 0
    shown = viewer.get("/profiles", params={"name": name, "retired": True}).json()["data"]
    assert [p["id"] for p in shown] == [pid]
    assert viewer.get(f"/profiles/{pid}").json()["retired_at"] is not None  # the cached description follows
    assert therapist.delete(f"/profiles/{pid}").status_code == 200  # idempotent
    pat = therapist.post(
        "/patients", json={"code": unique("R"), "name": "R", "date_of_birth": "1970-01-01", "side": "left"}
    ).json()
    body = {
        "patient_id": pat["id"],
        "profile_id": pid,
        "robot": "genu-1",
        "start": "2031-05-05T09:00:00Z",
        "params": {"gain_adm": [0.01] * 4, "speed_scale": 1.0},
    }
    r = therapist.post("/schedules", json=body)
    assert r.status_code == 422 and "is retired" in r.text, r.text
    actions = [e["action"] for e in admin.get("/audit", params={"entity": "profile", "entity_id": pid}).json()["data"]]
    assert actions == ["retire", "create"]


def test_the_check_previews_an_upload_and_stores_nothing(therapist, viewer, admin, lab_dir):
    before = counts(admin)
    files = {"position": ("t1.txt", (lab_dir / T1).read_bytes())}
    r = therapist.post("/profiles/check", files=files, data={"dt_s": "0.01"}, timeout=30.0)
    assert r.status_code == 200, r.text
    c = r.json()
    assert (c["rows"], c["has_force"], c["duration_s"]) == (4755, False, pytest.approx(47.54))
    assert c["feasibility"]["verdict"] == "evasion" and c["feasibility"]["singular_rows"] == [[1441, 3615]]
    # the preview's series are cut like a stored profile's plot: at most 2000 points, extremes kept
    assert len(c["plot"]["t"]) == len(c["plot"]["omega_min_deg"]) == 1902
    assert min(c["plot"]["omega_min_deg"][1440:3615]) < 2.0
    bad = therapist.post("/profiles/check", files={"position": ("p.txt", LONG + "0.1 0.2 abc 0.3\n")})
    assert bad.status_code == 422 and "row 102" in bad.json()["detail"][0]["msg"], bad.text
    assert viewer.post("/profiles/check", files=files).status_code == 403
    assert counts(admin) == before


def test_a_profile_with_a_singular_stretch_is_rehearsed_in_the_background(therapist, viewer, lab_dir):
    rows = (lab_dir / T1).read_text().splitlines()[1300:1800]  # 5 s across the start of T1's singular stretch
    r = upload(therapist, "\n".join(rows) + "\n")
    assert r.status_code == 201, r.text
    f = r.json()["feasibility"]
    assert f["verdict"] == "evasion" and f["predicted"] == {"status": "pending"}
    deadline = time.monotonic() + 120
    while (p := viewer.get(f"/profiles/{r.json()['id']}").json()["feasibility"]["predicted"])["status"] == "pending":
        assert time.monotonic() < deadline, p
        time.sleep(0.2)
    assert p["status"] == "done" and p["diverged"] is False, p
    assert 0 < p["omega_min_deg_min"] < 20 and len(p["delta_q_max_m"]) == 4 and p["evader_active_total_s"] >= 0
    clear = upload(therapist, LONG).json()["feasibility"]
    assert clear["verdict"] == "clear" and clear.get("predicted") is None  # nothing to predict


def test_a_20_cm_jump_or_a_period_of_1e_300_s_is_refused_at_upload_and_nothing_is_stored(therapist, admin):
    """The table of the safe-session issue: both were stored before, and the jump one was run."""
    before = counts(admin)
    r = upload(therapist, jump_table())
    assert r.status_code == 422
    assert r.json()["detail"] == [{"loc": ["body", "position"], "msg": JUMP_MESSAGE, "type": "value_error"}]
    r = upload(therapist, LONG, dt_s=1e-300)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "dt_s"]
    assert "1e-300 s is not a usable period: the core runs one row every 10 ms" in r.json()["detail"][0]["msg"]
    assert counts(admin) == before


def test_the_lab_s_t1_passes_the_motion_limits_with_its_figures(therapist, lab_dir):
    m = upload(therapist, (lab_dir / T1).read_bytes()).json()["feasibility"]["motion"]
    assert m["peak_speed_50ms"][:2] == pytest.approx([0.0199, 0.02], abs=1e-4)  # m/s, against 0.05
    assert 0.05 < m["peak_accel_m_per_s2"] < 0.08  # against 2 m/s²
    assert m["limits"] == {"speed": pytest.approx([0.05, 0.05, 0.349066, 0.349066]), "window_s": 0.05,
                           "accel_actuator_m_per_s2": 2.0}  # fmt: skip
