"""The ORM models: accounts, their bearer tokens, the audit trail, patients, exercise profiles, schedules.

Roles and sides are plain strings guarded by CHECK constraints (no native enum types, so migrations stay
identical on SQLite and PostgreSQL). Patients are never deleted: archiving sets ``archived_at``.
"""

from __future__ import annotations

from datetime import date, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    CheckConstraint,
    Date,
    Float,
    ForeignKey,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
    event,
)
from sqlalchemy.orm import Mapped, mapped_column, relationship

from db.base import Base, utcnow
from db.search import search_key

ROLES = ("admin", "therapist", "viewer")
"""admin: accounts and the audit trail; therapist: patients (and later profiles, schedules, sessions);
viewer: read-only."""
SIDES = ("left", "right", "both")
"""The affected knee."""
SCHEDULE_STATUSES = ("scheduled", "cancelled")


def _in(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


class User(Base):
    """An account. ``password_hash`` is an argon2id PHC string; ``name`` is unique."""

    __tablename__ = "users"
    __table_args__ = (CheckConstraint(_in("role", ROLES), name="role"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    role: Mapped[str] = mapped_column(String(16))
    password_hash: Mapped[str] = mapped_column(String(255))
    active: Mapped[bool] = mapped_column(default=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class ApiToken(Base):
    """An opaque bearer token: only its SHA-256 (hex) is stored, with its UTC expiry."""

    __tablename__ = "api_tokens"

    id: Mapped[int] = mapped_column(primary_key=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[datetime]

    user: Mapped[User] = relationship(lazy="joined")


class AuditEntry(Base):
    """One write: who (``user_id``, and ``actor`` the name at the time; ``cli`` from the command line),
    when (``at``, UTC), what (``action`` on ``entity`` number ``entity_id``), and the row before and after
    (JSON snapshots, ``None`` for a creation's before; never secrets)."""

    __tablename__ = "audit_entries"

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    actor: Mapped[str] = mapped_column(String(64))
    action: Mapped[str] = mapped_column(String(16))
    entity: Mapped[str] = mapped_column(String(32))
    entity_id: Mapped[int | None] = mapped_column(Integer)
    before: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    after: Mapped[dict[str, Any] | None] = mapped_column(JSON)


class Patient(Base):
    """A patient under a pseudonymous, unique ``code``; archived (``archived_at`` set), never deleted."""

    __tablename__ = "patients"
    __table_args__ = (CheckConstraint(_in("side", SIDES), name="side"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(String(32), unique=True)
    name: Mapped[str] = mapped_column(String(128))
    date_of_birth: Mapped[date] = mapped_column(Date)
    side: Mapped[str] = mapped_column(String(8))
    notes: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)
    archived_at: Mapped[datetime | None]
    # code and name folded (db.search): what the patient search compares, kept in step by _patient_key
    search_key: Mapped[str] = mapped_column(Text, default="")


@event.listens_for(Patient, "before_insert")
@event.listens_for(Patient, "before_update")
def _patient_key(_mapper: Any, _conn: Any, patient: Patient) -> None:
    patient.search_key = search_key(patient.code, patient.name)


class Profile(Base):
    """An exercise profile, immutable once stored: (``name``, ``version``) is unique and uploading a name
    again makes the next version. ``position`` (and ``force``, when given) are ``rows`` x 4 little-endian
    float64, row-major (``numpy.tobytes``); ``feasibility`` is the JSON report computed at upload."""

    __tablename__ = "profiles"
    __table_args__ = (
        UniqueConstraint("name", "version", name="uq_profiles_name_version"),
        CheckConstraint("version >= 1", name="version"),
        CheckConstraint("rows >= 1", name="rows"),
        CheckConstraint("dt_s > 0", name="dt_s"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(128), index=True)
    version: Mapped[int] = mapped_column(Integer)
    patient_id: Mapped[int | None] = mapped_column(ForeignKey("patients.id", ondelete="RESTRICT"), index=True)
    rows: Mapped[int] = mapped_column(Integer)
    dt_s: Mapped[float] = mapped_column(Float)
    position: Mapped[bytes] = mapped_column(LargeBinary)
    force: Mapped[bytes | None] = mapped_column(LargeBinary)
    feasibility: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    # retired: hidden from lists and booking, kept for the sessions that used it
    retired_at: Mapped[datetime | None]


class Schedule(Base):
    """One profile booked on one robot for one patient over [``start``, ``end``); ``blocked_until`` is
    ``end`` plus the setup margin, and two live schedules of a robot never overlap on [start, blocked_until).
    Cancelling sets ``status`` to cancelled (a schedule is never deleted)."""

    __tablename__ = "schedules"
    __table_args__ = (CheckConstraint(_in("status", SCHEDULE_STATUSES), name="status"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id", ondelete="RESTRICT"), index=True)
    profile_id: Mapped[int] = mapped_column(ForeignKey("profiles.id", ondelete="RESTRICT"), index=True)
    robot: Mapped[str] = mapped_column(String(64), index=True)
    start: Mapped[datetime] = mapped_column(index=True)
    end: Mapped[datetime]
    blocked_until: Mapped[datetime]
    duration_s: Mapped[float] = mapped_column(Float)
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16), default="scheduled")
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)
    cancelled_at: Mapped[datetime | None]


class Session(Base):
    """One run of a schedule on its robot. ``session_key`` is the core's session id (``s<id>-<schedule>``);
    ``state`` is the core's last reported state; ``outcome`` (the final state: finished, stopped or faulted,
    or interrupted when the core lost the session) is set once the core's session log is stored in
    ``SessionTick`` rows (``ticks_stored``), completely or as far as it goes (``record_complete``)."""

    __tablename__ = "sessions"

    id: Mapped[int] = mapped_column(primary_key=True)
    schedule_id: Mapped[int] = mapped_column(ForeignKey("schedules.id", ondelete="RESTRICT"), index=True)
    robot: Mapped[str] = mapped_column(String(64), index=True)
    session_key: Mapped[str] = mapped_column(String(64), unique=True)
    state: Mapped[str] = mapped_column(String(16))
    outcome: Mapped[str | None] = mapped_column(String(16))
    fault: Mapped[str | None] = mapped_column(Text)
    started_at: Mapped[datetime] = mapped_column(default=utcnow)
    ended_at: Mapped[datetime | None]
    ticks_stored: Mapped[int] = mapped_column(Integer, default=0)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    # None while the session runs; True once every tick of a closed log is stored; False when the log
    # can never be completed (the core restarted, or could not write it), with the reason in record_note
    record_complete: Mapped[bool | None]
    record_note: Mapped[str | None] = mapped_column(Text)


class SessionTick(Base):
    """One line of a session's log (``controlcore.wire.LOG_COLUMNS``, CSV text), ``seq`` from 0 without gaps."""

    __tablename__ = "session_ticks"
    __table_args__ = (UniqueConstraint("session_id", "seq", name="uq_session_ticks_session_id_seq"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    seq: Mapped[int] = mapped_column(Integer)
    line: Mapped[str] = mapped_column(Text)
