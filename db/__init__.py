"""The clinic's ORM models and engine (SQLAlchemy 2 only: no imports from backend, controlcore or drivers)."""

from db.base import Base, UTCDateTime, utcnow
from db.engine import make_engine, make_sessionmaker
from db.models import (
    ROLES,
    SCHEDULE_STATUSES,
    SIDES,
    ApiToken,
    AuditEntry,
    Patient,
    Profile,
    Schedule,
    Session,
    SessionTick,
    User,
)

__all__ = [
    "ROLES",
    "SCHEDULE_STATUSES",
    "SIDES",
    "ApiToken",
    "AuditEntry",
    "Base",
    "Patient",
    "Profile",
    "Schedule",
    "Session",
    "SessionTick",
    "UTCDateTime",
    "User",
    "make_engine",
    "make_sessionmaker",
    "utcnow",
]
