"""The clinic's ORM models and engine (SQLAlchemy 2 only: no imports from backend, controlcore or drivers)."""

from db.base import Base, UTCDateTime, utcnow
from db.engine import make_engine, make_sessionmaker
from db.models import ROLES, SIDES, ApiToken, AuditEntry, Patient, User

__all__ = [
    "ROLES",
    "SIDES",
    "ApiToken",
    "AuditEntry",
    "Base",
    "Patient",
    "UTCDateTime",
    "User",
    "make_engine",
    "make_sessionmaker",
    "utcnow",
]
