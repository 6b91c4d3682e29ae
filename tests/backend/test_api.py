"""The API over real HTTP (httpx to uvicorn on 127.0.0.1), on SQLite and PostgreSQL."""

from __future__ import annotations

import httpx
import pytest

from tests.backend.conftest import client_for, login, new_patient, unique


def test_healthz_reports_db_and_a_core_that_is_down(server):
    r = httpx.get(f"{server.url}/healthz")
    assert r.status_code == 200  # no core on the default endpoint: reported, not an error
    assert r.json() == {"status": "ok", "db": "ok", "core": "down"}


def test_openapi_lists_the_api_under_v1(server):
    paths = httpx.get(f"{server.url}/openapi.json").json()["paths"]
    assert {"/api/v1/auth/login", "/api/v1/patients", "/api/v1/patients/{patient_id}", "/api/v1/audit"} <= set(paths)
    assert "/api/v1/users" in paths and "/healthz" in paths


def test_login_ok_and_bad_password(server):
    ok = login(server, "root", "root-password")
    assert ok.status_code == 200 and ok.json()["token_type"] == "bearer"
    assert ok.json()["expires_at"].endswith(("Z", "+00:00"))
    for name, pw in (("root", "wrong-password"), ("nobody", "root-password")):
        bad = login(server, name, pw)
        assert bad.status_code == 401
        assert bad.json()["detail"].startswith("username or password")


def test_no_or_bad_token_is_401(server):
    r = httpx.get(f"{server.url}/api/v1/patients")
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert "not authenticated" in r.json()["detail"]
    r = httpx.get(f"{server.url}/api/v1/patients", headers={"Authorization": "Bearer not-a-token"})
    assert r.status_code == 401 and r.json()["detail"].startswith("token:")


def test_wrong_role_is_403(viewer, therapist):
    r = viewer.post("/patients", json={"code": "V1", "name": "x", "date_of_birth": "1970-01-01", "side": "left"})
    assert r.status_code == 403 and "viewer" in r.json()["detail"]
    assert viewer.get("/patients").status_code == 200
    assert therapist.get("/users").status_code == 403
    assert therapist.get("/audit").status_code == 403


def test_admin_creates_and_updates_users(server, admin):
    name = unique("maria")
    r = admin.post("/users", json={"name": name, "role": "therapist", "password": "long-enough-pass"})
    assert r.status_code == 201
    user = r.json()
    assert user["role"] == "therapist" and user["active"] and "password_hash" not in user
    assert admin.get(f"/users/{user['id']}").json()["name"] == name
    dup = admin.post("/users", json={"name": name, "role": "viewer", "password": "long-enough-pass"})
    assert dup.status_code == 409 and dup.json() == {"detail": "name: already used by another user"}
    bad = admin.post("/users", json={"name": unique("x"), "role": "root", "password": "long-enough-pass"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["msg"].startswith("role:")
    with client_for(server, name, "long-enough-pass") as c:
        assert c.get("/auth/me").json()["name"] == name
        off = admin.patch(f"/users/{user['id']}", json={"active": False})
        assert off.status_code == 200 and off.json()["active"] is False
        assert c.get("/auth/me").status_code == 401  # tokens revoked
    assert login(server, name, "long-enough-pass").status_code == 401
    assert admin.get("/users/999999").json() == {"detail": "user 999999: not found"}


def test_therapist_creates_updates_archives_and_searches(therapist):
    p = new_patient(therapist, name="Zélia Quintanilha", notes="ACL reconstruction")
    assert p["archived"] is False and p["side"] == "left"
    assert therapist.get(f"/patients/{p['id']}").json() == p
    r = therapist.patch(f"/patients/{p['id']}", json={"side": "both", "notes": "week 2"})
    assert r.status_code == 200 and r.json()["side"] == "both" and r.json()["name"] == p["name"]
    found = therapist.get("/patients", params={"q": "quintan"}).json()
    assert [x["id"] for x in found["data"]] == [p["id"]] and found["count"] == 1
    by_code = therapist.get("/patients", params={"q": p["code"].lower()}).json()
    assert p["id"] in [x["id"] for x in by_code["data"]]
    gone = therapist.delete(f"/patients/{p['id']}")
    assert gone.status_code == 200 and gone.json()["archived"] is True
    assert therapist.get("/patients", params={"q": "quintan"}).json()["count"] == 0
    shown = therapist.get("/patients", params={"q": "quintan", "archived": "true"}).json()
    assert [x["id"] for x in shown["data"]] == [p["id"]]
    assert therapist.get(f"/patients/{p['id']}").status_code == 200  # archived, never removed
    back = therapist.patch(f"/patients/{p['id']}", json={"archived": False})
    assert back.json()["archived"] is False


def test_search_ignores_accents_and_case_on_both_databases(therapist):
    p = new_patient(therapist, name="Søren Ñúñez-O'Brien")
    for q in ("nunez", "ñúñez", "ÑÚÑEZ", "SOREN ÑU", "o'brien"):
        found = therapist.get("/patients", params={"q": q}).json()
        assert [x["id"] for x in found["data"]] == [p["id"]], q
    assert therapist.get("/patients", params={"q": "nunezz"}).json()["count"] == 0
    therapist.patch(f"/patients/{p['id']}", json={"name": "Straße Ægir"})  # the key follows an edit
    assert therapist.get("/patients", params={"q": "nunez"}).json()["count"] == 0
    for q in ("strasse", "STRAẞE", "aegir"):
        assert [x["id"] for x in therapist.get("/patients", params={"q": q}).json()["data"]] == [p["id"]], q


def test_duplicate_code_is_409_naming_the_field(therapist):
    p = new_patient(therapist)
    r = therapist.post(
        "/patients", json={"code": p["code"], "name": "B", "date_of_birth": "1980-01-01", "side": "right"}
    )
    assert r.status_code == 409 and r.json() == {"detail": "code: already used by another patient"}
    other = new_patient(therapist)
    r = therapist.patch(f"/patients/{other['id']}", json={"code": p["code"]})
    assert r.status_code == 409 and r.json() == {"detail": "code: already used by another patient"}
    assert therapist.get(f"/patients/{other['id']}").json()["code"] == other["code"]  # nothing half-written


def test_unknown_id_is_404_naming_the_id(therapist):
    for r in (
        therapist.get("/patients/987654"),
        therapist.patch("/patients/987654", json={"name": "x"}),
        therapist.delete("/patients/987654"),
    ):
        assert r.status_code == 404 and r.json() == {"detail": "patient 987654: not found"}


@pytest.mark.parametrize(
    ("field", "value", "fragment"),
    [
        ("date_of_birth", "1961-02-30", "date_of_birth:"),
        ("date_of_birth", "2999-01-01", "date_of_birth: must be between"),
        ("side", "middle", "side:"),
        ("code", "has space", "code:"),
        ("name", "", "name:"),
    ],
)
def test_invalid_input_is_422_naming_the_field(therapist, field, value, fragment):
    body = {"code": unique("Q-"), "name": "A", "date_of_birth": "1970-01-01", "side": "left", field: value}
    r = therapist.post("/patients", json=body)
    assert r.status_code == 422
    (err,) = r.json()["detail"]
    assert err["loc"] == ["body", field] and err["msg"].startswith(fragment)
    p = new_patient(therapist)
    r = therapist.patch(f"/patients/{p['id']}", json={field: value})
    assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith(fragment)
    r = therapist.patch(f"/patients/{p['id']}", json={field: None})
    assert r.status_code == 422 and r.json()["detail"][0]["msg"] == f"{field}: {field} may be omitted but not null"


def test_every_write_is_audited_with_who_and_what(admin, therapist):
    me = therapist.get("/auth/me").json()
    p = new_patient(therapist)
    therapist.patch(f"/patients/{p['id']}", json={"name": "Renamed"})
    therapist.delete(f"/patients/{p['id']}")
    therapist.delete(f"/patients/{p['id']}")  # already archived: no write, no entry
    rows = admin.get("/audit", params={"entity": "patient", "entity_id": p["id"]}).json()
    assert rows["count"] == 3
    entries = list(reversed(rows["data"]))
    assert [e["action"] for e in entries] == ["create", "update", "archive"]
    assert {(e["user_id"], e["actor"]) for e in entries} == {(me["id"], me["name"])}
    assert entries[0]["before"] is None and entries[0]["after"]["code"] == p["code"]
    assert entries[1]["before"]["name"] == "Ana Souza" and entries[1]["after"]["name"] == "Renamed"
    assert entries[2]["before"]["archived_at"] is None and entries[2]["after"]["archived_at"] is not None
    users = admin.get("/audit", params={"entity": "user"}).json()["data"]
    created = [e for e in users if e["action"] == "create"]
    assert any(e["actor"] == "cli" and e["after"] == {"name": "root", "role": "admin", "active": True} for e in created)
    assert all("password" not in str(e["after"]) for e in users)
    assert any(e["action"] == "login" and e["user_id"] == me["id"] for e in users)


def test_rejected_writes_leave_no_audit_entry(admin, therapist):
    before = admin.get("/audit").json()["count"]
    p = new_patient(therapist)
    therapist.post("/patients", json={"code": p["code"], "name": "B", "date_of_birth": "1980-01-01", "side": "right"})
    therapist.patch(f"/patients/{p['id']}", json={"side": "middle"})
    assert admin.get("/audit").json()["count"] == before + 1


def test_logout_revokes_only_the_token_sent(server, admin):
    name = unique("leaving")
    r = admin.post("/users", json={"name": name, "role": "viewer", "password": "long-enough-pass"})
    assert r.status_code == 201, r.text
    user_id = r.json()["id"]
    with client_for(server, name, "long-enough-pass") as c, client_for(server, name, "long-enough-pass") as other:
        assert c.get("/auth/me").status_code == 200
        r = c.post("/auth/logout")
        assert r.status_code == 204 and r.content == b""
        r = c.get("/auth/me")
        assert r.status_code == 401 and r.json()["detail"].startswith("token:")
        assert c.post("/auth/logout").status_code == 401  # already revoked
        assert other.get("/auth/me").json()["name"] == name  # the account's other token stays valid
    assert httpx.post(f"{server.url}/api/v1/auth/logout").status_code == 401
    entries = admin.get("/audit", params={"entity": "user", "entity_id": user_id}).json()["data"]
    assert [e["action"] for e in entries] == ["logout", "login", "login", "create"]


def test_ids_and_offsets_beyond_the_databases_integers_are_422_naming_the_field(admin, therapist):
    """They were 500s (schemathesis): PostgreSQL's INTEGER overflows above 2**31 - 1 (SQLite's above
    2**63 - 1), and the drivers refuse such a parameter instead of matching no row."""
    big, huge = 2**31, 10**30
    cases = [
        (admin.get, f"/users/{huge}", "user_id"),
        (admin.patch, f"/users/{big}", "user_id"),
        (admin.get, f"/users?skip={huge}", "skip"),
        (admin.get, f"/audit?entity_id={big}", "entity_id"),
        (admin.get, f"/audit?skip={2**63}", "skip"),
        (therapist.get, f"/profiles/{big}", "profile_id"),
        (therapist.get, f"/profiles/{huge}/table", "profile_id"),
        (therapist.get, f"/profiles/{huge}/plot", "profile_id"),
        (therapist.post, f"/profiles/{huge}/rehearsals", "profile_id"),
        (therapist.get, f"/profiles?patient_id={big}", "patient_id"),
        (therapist.get, f"/profiles?skip={huge}", "skip"),
        (therapist.get, f"/schedules/{huge}", "schedule_id"),
        (therapist.patch, f"/schedules/{big}", "schedule_id"),
        (therapist.delete, f"/schedules/{big}", "schedule_id"),
        (therapist.get, f"/schedules?patient_id={huge}", "patient_id"),
        (therapist.get, f"/schedules?skip={big}", "skip"),
    ]
    for call, path, field in cases:
        kwargs = {"json": {}} if call.__name__ in ("patch", "post") else {}
        r = call(path, **kwargs)
        assert r.status_code == 422, (path, r.text)
        assert any(e["msg"] == f"{field}: Input should be less than or equal to 2147483647" for e in r.json()["detail"])
    body = {"patient_id": huge, "profile_id": 1, "robot": "r", "start": "2031-01-01T09:00:00Z"}
    r = therapist.post("/schedules", json=body | {"params": {"gain_adm": [0.01] * 4, "speed_scale": 1.0}})
    assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith("patient_id: Input should be less")
    r = therapist.post("/profiles", data={"name": "x", "patient_id": str(big)}, files={"position": ("p", "1 2 3 4\n")})
    assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith("patient_id: Input should be less")
    assert admin.get(f"/users/{big - 1}").json() == {"detail": f"user {big - 1}: not found"}  # the largest id


def test_profile_list_and_description_say_whether_there_is_a_force_table(therapist):
    """They no longer load the tables: has_force comes from the database."""
    pose = "0.048800 0.729100 0.072600 -0.024000\n" * 101
    name = unique("force-")
    with_force = therapist.post(
        "/profiles", data={"name": name}, files={"position": ("p", pose), "force": ("f", "1 2 3 4\n" * 101)}
    ).json()
    without = therapist.post("/profiles", data={"name": name}, files={"position": ("p", pose)}).json()
    assert (with_force["has_force"], without["has_force"]) == (True, False)
    listed = therapist.get("/profiles", params={"name": name}).json()["data"]
    assert listed == [with_force, without]
    assert [therapist.get(f"/profiles/{p['id']}").json() for p in (with_force, without)] == [with_force, without]
    assert therapist.get(f"/profiles/{with_force['id']}/table", params={"kind": "force"}).json()["rows"][0] == [
        1,
        2,
        3,
        4,
    ]
