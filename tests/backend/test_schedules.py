"""Schedules over real HTTP (uvicorn on 127.0.0.1), on SQLite and PostgreSQL: booking, validation, robot
conflicts with the 5 min setup margin (also under simultaneous bookings), archived patients, filters, PATCH,
cancel (refused once started) and the audit trail."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime, timedelta, timezone

import httpx
import pytest

from tests.backend.conftest import new_patient, unique

POSE = "0.048800 0.729100 0.072600 -0.024000\n"
PARAMS = {"gain_adm": [0.01, 0.01, 0.02, 0.02], "speed_scale": 1.0}
_day = iter(range(10, 10_000))


@pytest.fixture(scope="module")
def profile(therapist) -> dict:
    """1001 rows at 0.01 s: 10 s long."""
    r = therapist.post("/profiles", data={"name": unique("sched-")}, files={"position": ("p.txt", POSE * 1001)})
    assert r.status_code == 201, r.text
    return r.json()


def future(minutes: float = 0.0) -> datetime:
    """A fresh day far ahead (no clash between tests), plus ``minutes``."""
    base = datetime(2030, 1, 1, 9, 0, tzinfo=UTC) + timedelta(days=next(_day))
    return base + timedelta(minutes=minutes)


def book(therapist, patient, profile, when: datetime, robot: str = "genu-1", **over) -> httpx.Response:
    body = {
        "patient_id": patient["id"],
        "profile_id": profile["id"],
        "robot": robot,
        "start": when.isoformat(),
        "params": PARAMS,
    } | over
    return therapist.post("/schedules", json=body)


def test_book_a_schedule(therapist, viewer, profile):
    patient = new_patient(therapist)
    start = future().astimezone(timezone(timedelta(hours=2)))
    r = book(therapist, patient, profile, start, params={"gain_adm": [0.1] * 4, "speed_scale": 0.5})
    assert r.status_code == 201, r.text
    s = r.json()
    assert s["status"] == "scheduled" and s["robot"] == "genu-1" and s["cancelled_at"] is None
    assert s["duration_s"] == pytest.approx(20.0)  # 10 s at half speed
    assert datetime.fromisoformat(s["start"]) == start and s["start"].endswith(("Z", "+00:00"))
    assert datetime.fromisoformat(s["end"]) - start == timedelta(seconds=20)
    assert viewer.get(f"/schedules/{s['id']}").json() == s


def test_overlap_on_the_same_robot_is_refused_naming_the_schedule(therapist, profile):
    patient = new_patient(therapist)
    t0 = future()
    first = book(therapist, patient, profile, t0).json()
    # the first runs [t0, t0 + 10 s) and blocks the robot until t0 + 10 s + 5 min
    for start in (t0, t0 + timedelta(minutes=5), t0 - timedelta(seconds=5), t0 + timedelta(minutes=5, seconds=9)):
        r = book(therapist, patient, profile, start)
        assert r.status_code == 409, (start, r.text)
        assert r.json()["detail"].startswith(f"start: robot 'genu-1' is booked by schedule {first['id']} from ")
    # before: its own end + margin must stay clear of t0 (the intervals are half-open)
    r = book(therapist, patient, profile, t0 - timedelta(minutes=5, seconds=5))
    assert r.status_code == 409 and f"schedule {first['id']}" in r.json()["detail"]
    ok_before = book(therapist, patient, profile, t0 - timedelta(minutes=5, seconds=10))
    assert ok_before.status_code == 201, ok_before.text
    ok_after = book(therapist, patient, profile, t0 + timedelta(minutes=5, seconds=10))
    assert ok_after.status_code == 201, ok_after.text
    assert book(therapist, patient, profile, t0, robot="genu-2").status_code == 201  # another robot


def test_a_cancelled_schedule_frees_the_robot(therapist, profile, admin):
    patient = new_patient(therapist)
    t0 = future()
    first = book(therapist, patient, profile, t0).json()
    r = therapist.delete(f"/schedules/{first['id']}")
    assert r.status_code == 200 and r.json()["status"] == "cancelled" and r.json()["cancelled_at"]
    assert therapist.delete(f"/schedules/{first['id']}").status_code == 200  # idempotent
    assert book(therapist, patient, profile, t0).status_code == 201
    actions = [
        e["action"] for e in admin.get("/audit", params={"entity": "schedule", "entity_id": first["id"]}).json()["data"]
    ]
    assert actions == ["cancel", "create"]
    r = therapist.patch(f"/schedules/{first['id']}", json={"robot": "genu-3"})
    assert r.status_code == 409 and r.json()["detail"] == f"status: schedule {first['id']} is cancelled"


def test_patch_moves_and_rechecks(therapist, admin, profile):
    patient = new_patient(therapist)
    t0 = future()
    a = book(therapist, patient, profile, t0).json()
    b = book(therapist, patient, profile, t0 + timedelta(hours=1)).json()
    r = therapist.patch(f"/schedules/{b['id']}", json={"start": (t0 + timedelta(minutes=1)).isoformat()})
    assert r.status_code == 409 and f"schedule {a['id']}" in r.json()["detail"]
    assert therapist.get(f"/schedules/{b['id']}").json()["start"] == b["start"]  # unchanged
    r = therapist.patch(f"/schedules/{b['id']}", json={"params": {"gain_adm": [0.05] * 4, "speed_scale": 0.8}})
    assert r.status_code == 200, r.text
    assert r.json()["duration_s"] == pytest.approx(12.5) and r.json()["params"]["speed_scale"] == 0.8
    r = therapist.patch(f"/schedules/{a['id']}", json={"start": (t0 + timedelta(minutes=2)).isoformat()})
    assert r.status_code == 200, r.text  # moving within its own slot does not clash with itself
    entries = admin.get("/audit", params={"entity": "schedule", "entity_id": b["id"]}).json()["data"]
    assert [e["action"] for e in entries] == ["update", "create"]
    assert entries[0]["before"]["params"]["speed_scale"] == 1.0 and entries[0]["after"]["params"]["speed_scale"] == 0.8
    for body, field in (({"robot": None}, "robot"), ({"start": "2001-01-01T00:00:00Z"}, "start")):
        r = therapist.patch(f"/schedules/{b['id']}", json=body)
        assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith(f"{field}:")


def test_bad_bodies_name_the_field_and_write_nothing(therapist, admin, profile):
    patient = new_patient(therapist)
    before = admin.get("/audit", params={"entity": "schedule", "limit": 1}).json()["count"]
    t = future()
    cases = [
        ({"start": "2030-06-01T09:00:00"}, "start: Input should have timezone info"),
        ({"start": (datetime.now(UTC) - timedelta(minutes=1)).isoformat()}, "start: must not be in the past"),
        ({"start": "tomorrow"}, "start: Input should be a valid datetime"),
        ({"params": {"gain_adm": [0.01] * 3, "speed_scale": 1.0}}, "params.gain_adm: List should have at least 4"),
        (
            {"params": {"gain_adm": [0.01, 0.0, 0.01, 0.01], "speed_scale": 1.0}},
            "params.gain_adm.1: Input should be greater than 0",
        ),
        (
            {"params": {"gain_adm": [0.01, 0.01, 0.2, 0.01], "speed_scale": 1.0}},
            "params.gain_adm.2: Input should be less than or equal to 0.1",
        ),
        (
            {"params": {"gain_adm": [0.01] * 4, "speed_scale": 0.4}},
            "params.speed_scale: Input should be greater than or equal to 0.5",
        ),
        (
            {"params": {"gain_adm": [0.01] * 4, "speed_scale": 1.1}},
            "params.speed_scale: Input should be less than or equal to 1",
        ),
        ({"params": {"gain_adm": [0.01] * 4}}, "params.speed_scale: Field required"),
        ({"robot": ""}, "robot: String should have at least 1 character"),
        ({"robot": "genu 1"}, "robot: String should match pattern"),
        ({"patient_id": 424242}, "patient_id: no patient 424242"),
        ({"profile_id": 424242}, "profile_id: no profile 424242"),
    ]
    for over, msg in cases:
        r = book(therapist, patient, profile, t, **over)
        assert r.status_code == 422, (over, r.text)
        assert r.json()["detail"][0]["msg"].startswith(msg), (msg, r.json())
    assert admin.get("/audit", params={"entity": "schedule", "limit": 1}).json()["count"] == before
    assert therapist.get("/schedules", params={"patient_id": patient["id"], "cancelled": True}).json()["count"] == 0


def test_archived_patient_foreign_profile_and_infeasible_profile_are_refused(therapist, profile):
    archived = new_patient(therapist)
    assert therapist.delete(f"/patients/{archived['id']}").status_code == 200
    r = book(therapist, archived, profile, future())
    assert (
        r.status_code == 409
        and r.json()["detail"] == f"patient_id: patient {archived['id']} is archived (restore it first)"
    )
    owner, other = new_patient(therapist), new_patient(therapist)
    own = therapist.post(
        "/profiles",
        data={"name": unique("own-"), "patient_id": str(owner["id"])},
        files={"position": ("p", POSE * 101)},
    ).json()
    r = book(therapist, other, own, future())
    assert (
        r.status_code == 422
        and r.json()["detail"][0]["msg"]
        == f"profile_id: profile {own['name']} v1 is made for patient {owner['code']}, not for {other['code']}: "
        f"use a lab template or one of {other['code']}'s profiles"
    )
    assert book(therapist, owner, own, future()).status_code == 201
    bad = therapist.post(
        "/profiles", data={"name": unique("far-")}, files={"position": ("p", "0.0388 0.4 0.11 0.06\n" * 101)}
    ).json()
    r = book(therapist, owner, bad, future())
    assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith(
        f"profile_id: profile {bad['id']} leaves the robot's limits"
    )


def test_list_filters(therapist, viewer, profile):
    p1, p2 = new_patient(therapist), new_patient(therapist)
    t0 = future()
    robot = unique("r")
    s1 = book(therapist, p1, profile, t0, robot=robot).json()
    s2 = book(therapist, p2, profile, t0 + timedelta(hours=2), robot=robot).json()
    s3 = book(therapist, p1, profile, t0 + timedelta(hours=4), robot=robot).json()
    ids = lambda **q: [s["id"] for s in viewer.get("/schedules", params=q).json()["data"]]  # noqa: E731
    assert ids(robot=robot) == [s1["id"], s2["id"], s3["id"]]
    assert ids(robot=robot, patient_id=p1["id"]) == [s1["id"], s3["id"]]
    frm, to = (t0 + timedelta(hours=1)).isoformat(), (t0 + timedelta(hours=3)).isoformat()
    assert ids(robot=robot, **{"from": frm, "to": to}) == [s2["id"]]
    assert ids(robot=robot, **{"from": (t0 + timedelta(seconds=5)).isoformat()}) == [s1["id"], s2["id"], s3["id"]]
    therapist.delete(f"/schedules/{s2['id']}")
    assert ids(robot=robot) == [s1["id"], s3["id"]]
    assert ids(robot=robot, cancelled=True) == [s1["id"], s2["id"], s3["id"]]
    r = viewer.get("/schedules", params={"from": to, "to": frm})
    assert r.status_code == 422 and r.json()["detail"][0]["msg"] == "to: must be after from"
    r = viewer.get("/schedules", params={"from": "2030-01-01T00:00:00"})
    assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith("from:")


def test_roles_and_not_found(server, therapist, viewer, profile):
    patient = new_patient(therapist)
    assert book(viewer, patient, profile, future()).status_code == 403
    assert httpx.get(f"{server.url}/api/v1/schedules").status_code == 401
    assert viewer.get("/schedules/999999").json()["detail"] == "schedule 999999: not found"
    assert therapist.patch("/schedules/999999", json={"robot": "x"}).status_code == 404
    assert therapist.delete("/schedules/999999").status_code == 404
    s = book(therapist, patient, profile, future()).json()
    assert viewer.delete(f"/schedules/{s['id']}").status_code == 403
    assert viewer.patch(f"/schedules/{s['id']}", json={"robot": "x"}).status_code == 403


def test_simultaneous_bookings_of_one_slot_give_one_201_and_nine_409(server, therapist, profile):
    """Ten threads book overlapping slots of one robot at once: the overlap check and the insert of each
    booking run under the robot's lock (PostgreSQL: advisory lock; SQLite: BEGIN IMMEDIATE), so exactly
    one wins whatever the interleaving."""
    patient = new_patient(therapist)
    t0 = future()
    robot = unique("race-")
    barrier = threading.Barrier(10)

    def attempt(i: int) -> httpx.Response:
        with httpx.Client(base_url=therapist.base_url, headers=therapist.headers, timeout=60.0) as c:
            barrier.wait()  # every thread has its connection ready: the posts leave together
            return book(c, patient, profile, t0 + timedelta(seconds=10 * i), robot=robot)

    with ThreadPoolExecutor(max_workers=10) as pool:
        codes = sorted(r.status_code for r in pool.map(attempt, range(10)))
    assert codes == [201] + [409] * 9
    listed = therapist.get("/schedules", params={"robot": robot}).json()
    assert listed["count"] == 1


def test_a_started_schedule_cannot_be_cancelled(server_db, therapist, admin, profile):
    """A session row (as start_session commits once the core has started) pins its schedule: DELETE is a
    409 naming the session and changes nothing."""
    from db.models import Session

    patient = new_patient(therapist)
    s = book(therapist, patient, profile, future()).json()
    with server_db() as db:
        run = Session(
            schedule_id=s["id"], robot=s["robot"], session_key=unique("k-"), state="finished", outcome="finished"
        )
        db.add(run)
        db.commit()
    r = therapist.delete(f"/schedules/{s['id']}")
    assert r.status_code == 409, r.text
    assert (
        r.json()["detail"]
        == f"session: schedule {s['id']} has been started as session {run.id}, it cannot be cancelled"
    )
    assert therapist.get(f"/schedules/{s['id']}").json() == s | {"state": "done", "session_id": run.id}
    actions = [
        e["action"] for e in admin.get("/audit", params={"entity": "schedule", "entity_id": s["id"]}).json()["data"]
    ]
    assert actions == ["create"]


def test_times_at_the_edge_of_the_calendar_are_422_not_500(therapist, profile):
    """They were 500s (schemathesis): a time that leaves years 1-9999 once in UTC, or a run ending after
    9999-12-31, overflowed Python's datetime."""
    patient = new_patient(therapist)
    out_of_range = "out of range: it must fall within the years 1 to 9999 in UTC"
    r = book(therapist, patient, profile, datetime(9999, 12, 31, 23, 59, tzinfo=timezone(-timedelta(hours=5))))
    assert r.status_code == 422 and r.json()["detail"][0]["msg"] == f"start: {out_of_range}", r.text
    r = book(therapist, patient, profile, datetime(9999, 12, 31, 23, 56, tzinfo=UTC))  # + 10 s + 5 min setup
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["msg"] == "start: the run and its setup would end after year 9999"
    s = book(therapist, patient, profile, future()).json()
    for start in ("9999-12-31T23:59:00-05:00", "9999-12-31T23:56:00Z"):
        r = therapist.patch(f"/schedules/{s['id']}", json={"start": start})
        assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith("start: "), r.text
    assert therapist.get(f"/schedules/{s['id']}").json() == s
    for param, value in (("from", "9999-12-31T23:59:00-05:00"), ("to", "0001-01-01T00:00:00+01:00")):
        r = therapist.get("/schedules", params={param: value})
        assert r.status_code == 422 and r.json()["detail"][0]["msg"] == f"{param}: {out_of_range}", r.text


def _run(server_db, schedule: dict, outcome: str | None) -> int:
    """A session row of ``schedule`` (as start_session commits it), ended with ``outcome`` or still open."""
    from db.models import Session

    with server_db() as db:
        run = Session(
            schedule_id=schedule["id"],
            robot=schedule["robot"],
            session_key=unique("k-"),
            state=outcome or "running",
            outcome=outcome,
        )
        db.add(run)
        db.commit()
        return run.id


def test_a_booking_ends_done_interrupted_cancelled_or_missed(server_db, therapist, profile):
    from db.models import Schedule

    patient = new_patient(therapist)
    done, stopped, running, cancelled = (book(therapist, patient, profile, future()).json() for _ in range(4))
    _run(server_db, done, "finished")
    _run(server_db, stopped, "stopped")
    _run(server_db, running, None)
    therapist.delete(f"/schedules/{cancelled['id']}")
    missed = book(therapist, patient, profile, future()).json()
    with server_db() as db:  # a booking whose time has passed without a run (a start in the past is refused)
        row = db.get(Schedule, missed["id"])
        row.start, row.end = datetime(2024, 1, 1, 9, tzinfo=UTC), datetime(2024, 1, 1, 9, 0, 10, tzinfo=UTC)
        row.blocked_until = row.end + timedelta(minutes=5)
        db.commit()
    states = {
        s["id"]: (s["state"], s["session_id"] is not None)
        for s in therapist.get("/schedules", params={"patient_id": patient["id"], "cancelled": True}).json()["data"]
    }
    assert states == {
        done["id"]: ("done", True),
        stopped["id"]: ("interrupted", True),
        running["id"]: ("running", True),
        cancelled["id"]: ("cancelled", False),
        missed["id"]: ("missed", False),
    }
    r = therapist.post("/sessions", json={"schedule_id": missed["id"]})
    assert r.status_code == 409 and "ended at 2024-01-01 09:00 UTC without a run: book it again" in r.text, r.text


def test_one_booking_one_run_and_its_start_window(server_db, therapist, profile):
    patient = new_patient(therapist)
    ran = book(therapist, patient, profile, future()).json()
    sid = _run(server_db, ran, "finished")
    r = therapist.post("/sessions", json={"schedule_id": ran["id"]})
    assert r.status_code == 409, r.text
    assert r.json()["detail"] == (
        f"schedule_id: schedule {ran['id']} has already been run as session {sid} (finished): "
        "one booking is one run, book a repeat"
    )
    r = therapist.patch(f"/schedules/{ran['id']}", json={"start": future().isoformat()})
    assert r.status_code == 409 and f"has been run as session {sid}" in r.text, r.text
    later = book(therapist, patient, profile, datetime.now(UTC) + timedelta(minutes=61)).json()
    r = therapist.post("/sessions", json={"schedule_id": later["id"]})  # refused before any core is asked
    assert r.status_code == 409, r.text
    assert "its session may start from 60 min before" in r.json()["detail"], r.text
    assert therapist.get("/sessions", params={"schedule_id": later["id"]}).json()["count"] == 0


def test_a_run_that_ended_frees_the_rest_of_its_slot(server_db, therapist, profile):
    patient = new_patient(therapist)
    at = future()
    first = book(therapist, patient, profile, at).json()
    assert book(therapist, patient, profile, at + timedelta(minutes=2)).status_code == 409
    _run(server_db, first, None)  # running: the slot is still taken
    assert book(therapist, patient, profile, at + timedelta(minutes=2)).status_code == 409
    with server_db() as db:
        from db.models import Session

        run = db.query(Session).filter_by(schedule_id=first["id"]).one()
        run.outcome = run.state = "stopped"
        db.commit()
    r = book(therapist, patient, profile, at + timedelta(seconds=3))
    assert r.status_code == 201, r.text
