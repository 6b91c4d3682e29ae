"""Schedules: booked, changed and cancelled (never deleted); two live schedules of one robot never overlap
on [start, end + SETUP_MARGIN), except that a booking whose run has ended frees the rest of its slot. One
booking is one run, started from START_EARLY before its start until its end (``crud.sessions``); its
``state`` (``booking_state``) says how it ended: done, interrupted, cancelled or missed. A run at
``speed_scale`` s plays the profile's tables resampled in time (``resample``): round((N - 1) / s) + 1 rows
at the same dt, which is what ``duration_s`` counts."""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import Connection, exists, select, text
from sqlalchemy.orm import Session

from backend.crud import audit, pages
from backend.crud.errors import Conflict, Invalid, NotFound
from db.base import utcnow
from db.models import Patient, Profile, Schedule
from db.models import Session as RunSession

SETUP_MARGIN = timedelta(minutes=5)
START_EARLY = timedelta(minutes=60)
"""A session may start this long before its booking's start (the patient is early, the robot free)."""
FIELDS = ("patient_id", "profile_id", "robot", "start", "end", "duration_s", "params", "status", "cancelled_at")
_T = Schedule.__table__
_S = RunSession.__table__
DERIVED = ("state", "session_id")
"""Fields of the public schedule computed from its run, not stored."""
BOOKING_STATES = ("scheduled", "running", "done", "interrupted", "cancelled", "missed")


def booking_state(status: str, end: datetime, outcome: str | None, has_run: bool, now: datetime) -> str:
    """scheduled (not run yet, its end ahead), running (its run open), done (the run finished), interrupted
    (the run was stopped, faulted or lost), cancelled, or missed (never run, its end passed)."""
    if status == "cancelled":
        return "cancelled"
    if has_run:
        if outcome is None:
            return "running"
        return "done" if outcome == "finished" else "interrupted"
    return "missed" if end <= now else "scheduled"


def _last_run(column: str):
    """The schedule's newest session's ``column`` (a correlated scalar subquery)."""
    q = select(_S.c[column]).where(_S.c.schedule_id == _T.c.id).order_by(_S.c.id.desc()).limit(1)
    return q.correlate(_T).scalar_subquery()


def _columns(fields: tuple[str, ...]) -> list:
    stored = [_T.c[f] for f in fields if f not in DERIVED]
    need = [_T.c[f] for f in ("status", "end") if f not in fields]
    return [*stored, *need, _last_run("id").label("run_id"), _last_run("outcome").label("run_outcome")]


def _public(row: Any, fields: tuple[str, ...], now: datetime) -> dict[str, Any]:
    m = row._mapping
    out = {f: m[f] for f in fields if f not in DERIVED}
    if "session_id" in fields:
        out["session_id"] = m["run_id"]
    if "state" in fields:
        out["state"] = booking_state(m["status"], m["end"], m["run_outcome"], m["run_id"] is not None, now)
    return out


def run_rows(rows: int, speed_scale: float) -> int:
    """Rows of a run at ``speed_scale`` of a table of ``rows`` rows (same dt): it lasts duration / s."""
    return round((rows - 1) / speed_scale) + 1


def resample(table: np.ndarray, speed_scale: float) -> np.ndarray:
    """``table`` (rows x columns, one row per dt) played at ``speed_scale``: run_rows rows at the same dt,
    linearly interpolated per column; the first and last rows are kept exactly (the run starts and ends
    at the profile's poses)."""
    n = len(table)
    at = np.linspace(0.0, n - 1.0, run_rows(n, speed_scale))
    return np.column_stack([np.interp(at, np.arange(n), table[:, c]) for c in range(table.shape[1])])


def get_schedule(session: Session, schedule_id: int) -> Schedule:
    s = session.get(Schedule, schedule_id)
    if s is None:
        raise NotFound("schedule", schedule_id)
    return s


def describe_schedule(conn: Connection, schedule_id: int, fields: tuple[str, ...]) -> dict[str, Any]:
    """The schedule's columns ``fields``, read without the ORM (cheaper: see ``patients.list_patients``)."""
    row = conn.execute(select(*_columns(fields)).where(_T.c.id == schedule_id)).first()
    if row is None:
        raise NotFound("schedule", schedule_id)
    return _public(row, fields, utcnow())


def list_schedules(
    conn: Connection,
    patient_id: int | None,
    robot: str | None,
    start_from: datetime | None,
    start_to: datetime | None,
    cancelled: bool,
    skip: int,
    limit: int,
    fields: tuple[str, ...],
) -> tuple[list[dict[str, Any]], int]:
    """Ordered by start; ``from``/``to`` keep the schedules overlapping [from, to). The page is of dicts of
    the columns ``fields``, read without the ORM (cheaper: see ``patients.list_patients``)."""
    q = select(_T.c.id)
    if patient_id is not None:
        q = q.where(_T.c.patient_id == patient_id)
    if robot is not None:
        q = q.where(_T.c.robot == robot)
    if start_from is not None:
        q = q.where(_T.c.end > start_from)
    if start_to is not None:
        q = q.where(_T.c.start < start_to)
    if not cancelled:
        q = q.where(_T.c.status == "scheduled")
    page = q.with_only_columns(*_columns(fields)).order_by(_T.c.start, _T.c.id).offset(skip).limit(limit)
    now = utcnow()
    rows = [_public(row, fields, now) for row in conn.execute(page)]
    return rows, pages.total(conn, q, skip, limit, len(rows))


def _profile_for(session: Session, patient_id: int, profile_id: int) -> Profile:
    patient = session.get(Patient, patient_id)
    if patient is None:
        raise Invalid("patient_id", f"no patient {patient_id}")
    if patient.archived_at is not None:
        raise Conflict("patient_id", f"patient {patient_id} is archived (restore it first)")
    profile = session.get(Profile, profile_id)
    if profile is None:
        raise Invalid("profile_id", f"no profile {profile_id}")
    if profile.retired_at is not None:
        raise Invalid("profile_id", f"profile {profile_id} ({profile.name} v{profile.version}) is retired")
    if profile.patient_id is not None and profile.patient_id != patient_id:
        owner = session.get(Patient, profile.patient_id)
        raise Invalid(
            "profile_id",
            f"profile {profile.name} v{profile.version} is made for patient {owner.code if owner else '?'}, "
            f"not for {patient.code}: use a lab template or one of {patient.code}'s profiles",
        )
    if not profile.feasibility["within_limits"]:
        raise Invalid(
            "profile_id", f"profile {profile_id} leaves the robot's limits: {profile.feasibility['problems'][0]}"
        )
    return profile


def _place(session: Session, s: Schedule, profile: Profile) -> None:
    """Set end/blocked_until from the profile and speed_scale, then refuse (409) an overlap on the robot.

    The overlap check and the caller's write must be one serialised step, or two simultaneous bookings
    both see a free robot: PostgreSQL takes an advisory lock per robot; SQLite (whose driver otherwise
    begins the transaction only at the INSERT, after the check) takes the database's write lock now with
    BEGIN IMMEDIATE. Both are held until the caller's commit or rollback.
    """
    s.duration_s = (run_rows(profile.rows, float(s.params["speed_scale"])) - 1) * profile.dt_s
    try:
        s.end = s.start + timedelta(seconds=s.duration_s)
        s.blocked_until = s.end + SETUP_MARGIN
    except OverflowError:  # a start in the last minutes of year 9999 (it was a 500)
        raise Invalid("start", f"start: the run and its setup would end after year {datetime.max.year}") from None
    dialect = session.get_bind().dialect.name
    if dialect == "postgresql":
        session.execute(text("SELECT pg_advisory_xact_lock(hashtext(:robot))"), {"robot": s.robot})
    elif dialect == "sqlite":
        with session.no_autoflush:  # a flush first would open a deferred transaction, and BEGIN would fail
            session.execute(text("BEGIN IMMEDIATE"))
    q = select(Schedule).where(
        Schedule.robot == s.robot,
        Schedule.status == "scheduled",
        Schedule.start < s.blocked_until,
        Schedule.blocked_until > s.start,
        ~exists().where(RunSession.schedule_id == Schedule.id, RunSession.outcome.is_not(None)),
    )
    if s.id is not None:
        q = q.where(Schedule.id != s.id)
    with session.no_autoflush:
        other = session.scalars(q.order_by(Schedule.start).limit(1)).first()
    if other is not None:
        raise Conflict(
            "start",
            f"robot {s.robot!r} is booked by schedule {other.id} from {other.start.isoformat()} "
            f"to {other.end.isoformat()} (+{SETUP_MARGIN.seconds // 60} min setup)",
        )


def create_schedule(session: Session, actor: audit.Actor, data: dict[str, Any]) -> Schedule:
    profile = _profile_for(session, data["patient_id"], data["profile_id"])
    s = Schedule(**data, status="scheduled", created_by=actor.id)
    try:
        _place(session, s, profile)
        session.add(s)
        session.flush()
        audit.record(session, actor, "create", "schedule", s.id, None, audit.snapshot(s, FIELDS))
        session.commit()
    except Exception:
        session.rollback()
        raise
    return s


def _live(session: Session, s: Schedule) -> None:
    if s.status != "scheduled":
        raise Conflict("status", f"schedule {s.id} is cancelled")
    run = session.scalar(select(RunSession.id).where(RunSession.schedule_id == s.id).order_by(RunSession.id))
    if run is not None:
        raise Conflict("start", f"schedule {s.id} has been run as session {run}: book a new one instead")
    if s.start <= utcnow():
        raise Conflict("start", f"schedule {s.id} has already started")


def update_schedule(session: Session, actor: audit.Actor, schedule_id: int, changes: dict[str, Any]) -> Schedule:
    s = get_schedule(session, schedule_id)
    _live(session, s)
    before = audit.snapshot(s, FIELDS)
    try:
        profile = _profile_for(session, s.patient_id, s.profile_id)
        for k, v in changes.items():
            setattr(s, k, v)
        _place(session, s, profile)
        s.updated_at = utcnow()
        audit.record(session, actor, "update", "schedule", s.id, before, audit.snapshot(s, FIELDS))
        session.commit()
    except Exception:
        session.rollback()
        raise
    return s


def cancel_schedule(session: Session, actor: audit.Actor, schedule_id: int) -> Schedule:
    """Cancel (idempotent: cancelling a cancelled schedule changes and records nothing). A schedule that has
    been started as a session is refused (409 naming the session): its run is recorded against it."""
    s = get_schedule(session, schedule_id)
    if s.status == "cancelled":
        return s
    run = session.scalar(select(RunSession.id).where(RunSession.schedule_id == s.id).order_by(RunSession.id))
    if run is not None:
        raise Conflict("session", f"schedule {s.id} has been started as session {run}, it cannot be cancelled")
    before = audit.snapshot(s, FIELDS)
    s.status = "cancelled"
    s.cancelled_at = s.updated_at = utcnow()
    audit.record(session, actor, "cancel", "schedule", s.id, before, audit.snapshot(s, FIELDS))
    session.commit()
    return s
