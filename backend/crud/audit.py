"""The audit trail: one row per write, added to the caller's transaction."""

from __future__ import annotations

from datetime import date, datetime
from typing import Any, Protocol

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from db.models import AuditEntry

CLI_ACTOR = "cli"


class Actor(Protocol):
    """Who writes: a ``db.models.User`` or the request's ``token_cache.Principal`` (the audit reads these two)."""

    @property
    def id(self) -> int: ...

    @property
    def name(self) -> str: ...


def snapshot(row: Any, fields: tuple[str, ...]) -> dict[str, Any]:
    """A JSON-ready copy of ``fields`` of ``row`` (dates and datetimes as ISO 8601 strings)."""
    out: dict[str, Any] = {}
    for f in fields:
        v = getattr(row, f)
        out[f] = v.isoformat() if isinstance(v, date | datetime) else v
    return out


def record(
    session: Session,
    actor: Actor | None,
    action: str,
    entity: str,
    entity_id: int | None,
    before: dict[str, Any] | None,
    after: dict[str, Any] | None,
) -> AuditEntry:
    """Add the audit row (not committed: the caller commits it with the write). ``actor`` None = the CLI."""
    entry = AuditEntry(
        user_id=actor.id if actor else None,
        actor=actor.name if actor else CLI_ACTOR,
        action=action,
        entity=entity,
        entity_id=entity_id,
        before=before,
        after=after,
    )
    session.add(entry)
    return entry


def list_entries(
    session: Session, entity: str | None, entity_id: int | None, skip: int, limit: int
) -> tuple[list[AuditEntry], int]:
    """Newest first, optionally for one entity (and id); returns the page and the total count."""
    q = select(AuditEntry)
    if entity is not None:
        q = q.where(AuditEntry.entity == entity)
    if entity_id is not None:
        q = q.where(AuditEntry.entity_id == entity_id)
    count = session.scalar(select(func.count()).select_from(q.subquery())) or 0
    rows = session.scalars(q.order_by(AuditEntry.id.desc()).offset(skip).limit(limit)).all()
    return list(rows), count
