"""Patients: created, updated, archived (never deleted)."""

from __future__ import annotations

from typing import Any

from sqlalchemy import Connection, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend.crud import audit, pages
from backend.crud.errors import Conflict, NotFound
from db.base import utcnow
from db.models import Patient
from db.search import fold

FIELDS = ("code", "name", "date_of_birth", "side", "notes", "archived_at")
DUPLICATE_CODE = ("code", "already used by another patient")
_T = Patient.__table__


def get_patient(session: Session, patient_id: int) -> Patient:
    patient = session.get(Patient, patient_id)
    if patient is None:
        raise NotFound("patient", patient_id)
    return patient


def describe_patient(conn: Connection, patient_id: int, fields: tuple[str, ...]) -> dict[str, Any]:
    """The patient's columns ``fields``, read without the ORM (cheaper: see ``list_patients``)."""
    row = conn.execute(select(*(_T.c[f] for f in fields)).where(_T.c.id == patient_id)).first()
    if row is None:
        raise NotFound("patient", patient_id)
    return dict(zip(fields, row, strict=True))


def list_patients(
    conn: Connection, search: str | None, archived: bool, skip: int, limit: int, fields: tuple[str, ...]
) -> tuple[list[dict[str, Any]], int]:
    """Ordered by code. ``search`` matches code or name, case-insensitively, anywhere; archived patients
    are included only when ``archived`` is true. The page is of dicts of the columns ``fields``, read with
    SQLAlchemy Core on the table: no ORM instances, nor the ORM's handling of the statement and its
    session (together about half of a read's database time)."""
    q = select(_T.c.id)
    if not archived:
        q = q.where(_T.c.archived_at.is_(None))
    if search:
        folded = fold(search).replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
        q = q.where(_T.c.search_key.like(f"%{folded}%", escape="\\"))
    page = q.with_only_columns(*(_T.c[f] for f in fields)).order_by(_T.c.code).offset(skip).limit(limit)
    rows = [dict(zip(fields, row, strict=True)) for row in conn.execute(page)]
    return rows, pages.total(conn, q, skip, limit, len(rows))


def _code_taken(session: Session, code: str, other_than: int | None = None) -> bool:
    q = select(Patient.id).where(Patient.code == code)
    if other_than is not None:
        q = q.where(Patient.id != other_than)
    return session.scalar(q) is not None


def _commit(session: Session) -> None:
    try:
        session.commit()
    except IntegrityError:  # a concurrent insert won the race for the code
        session.rollback()
        raise Conflict(*DUPLICATE_CODE) from None


def create_patient(session: Session, actor: audit.Actor, data: dict[str, Any]) -> Patient:
    if _code_taken(session, data["code"]):
        raise Conflict(*DUPLICATE_CODE)
    patient = Patient(**data)
    session.add(patient)
    try:
        session.flush()
    except IntegrityError:
        session.rollback()
        raise Conflict(*DUPLICATE_CODE) from None
    audit.record(session, actor, "create", "patient", patient.id, None, audit.snapshot(patient, FIELDS))
    _commit(session)
    return patient


def update_patient(session: Session, actor: audit.Actor, patient_id: int, changes: dict[str, Any]) -> Patient:
    """Apply the PATCH ``changes``; ``archived`` true/false archives or restores."""
    patient = get_patient(session, patient_id)
    if "code" in changes and _code_taken(session, changes["code"], other_than=patient.id):
        raise Conflict(*DUPLICATE_CODE)
    before = audit.snapshot(patient, FIELDS)
    archived = changes.pop("archived", None)
    for k, v in changes.items():
        setattr(patient, k, v)
    if archived is not None and archived != (patient.archived_at is not None):
        patient.archived_at = utcnow() if archived else None
    patient.updated_at = utcnow()
    audit.record(session, actor, "update", "patient", patient.id, before, audit.snapshot(patient, FIELDS))
    _commit(session)
    return patient


def archive_patient(session: Session, actor: audit.Actor, patient_id: int) -> Patient:
    """Archive (idempotent: archiving an archived patient changes nothing and records nothing)."""
    patient = get_patient(session, patient_id)
    if patient.archived_at is not None:
        return patient
    before = audit.snapshot(patient, FIELDS)
    patient.archived_at = patient.updated_at = utcnow()
    audit.record(session, actor, "archive", "patient", patient.id, before, audit.snapshot(patient, FIELDS))
    _commit(session)
    return patient
