"""Patients: any role reads (also a patient's session trends), therapists write; DELETE archives (a patient
is never removed)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, status
from pydantic import TypeAdapter
from sqlalchemy import Connection

from backend import records
from backend.crud import patients as crud
from backend.deps import ReaderUser, SessionDep, TherapistUser, in_thread
from backend.schemas.common import DB_INT_MAX, Id
from backend.schemas.patients import (
    PatientCreate,
    PatientPublic,
    PatientsPublic,
    PatientTrends,
    PatientUpdate,
    TrendSession,
)

router = APIRouter(prefix="/patients", tags=["patients"])


_FIELDS = tuple(PatientPublic.model_fields)
_PAGE = TypeAdapter(list[PatientPublic])


def _page(conn: Connection, q: str | None, archived: bool, skip: int, limit: int) -> PatientsPublic:
    rows, count = crud.list_patients(conn, q, archived, skip, limit, _FIELDS)
    return PatientsPublic(data=_PAGE.validate_python(rows), count=count)


def _one(conn: Connection, patient_id: int) -> PatientPublic:
    return PatientPublic.model_validate(crud.describe_patient(conn, patient_id, _FIELDS))


# The two reads are ``async``, their database work one hop to the thread pool (``deps.in_thread``).
@router.get("")
async def list_patients(
    request: Request,
    _: ReaderUser,
    q: Annotated[str | None, Query(max_length=128, description="part of the code or name")] = None,
    archived: Annotated[bool, Query(description="include archived patients")] = False,
    skip: Annotated[int, Query(ge=0, le=DB_INT_MAX)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> PatientsPublic:
    return await in_thread(request, _page, q, archived, skip, limit)


@router.post("", status_code=status.HTTP_201_CREATED)
def create_patient(session: SessionDep, user: TherapistUser, body: PatientCreate) -> PatientPublic:
    """409 ``code: already used by another patient`` on a taken code."""
    return PatientPublic.model_validate(crud.create_patient(session, user, body.model_dump()))


@router.get("/{patient_id}")
async def get_patient(request: Request, _: ReaderUser, patient_id: Id) -> PatientPublic:
    return await in_thread(request, _one, patient_id)


@router.patch("/{patient_id}")
def update_patient(session: SessionDep, user: TherapistUser, patient_id: Id, body: PatientUpdate) -> PatientPublic:
    changes = body.model_dump(exclude_unset=True)
    return PatientPublic.model_validate(crud.update_patient(session, user, patient_id, changes))


@router.delete("/{patient_id}")
def archive_patient(session: SessionDep, user: TherapistUser, patient_id: Id) -> PatientPublic:
    """Archives the patient and returns it (restore with PATCH ``{"archived": false}``)."""
    return PatientPublic.model_validate(crud.archive_patient(session, user, patient_id))


@router.get("/{patient_id}/trends")
def get_trends(session: SessionDep, _: ReaderUser, patient_id: Id) -> PatientTrends:
    """The summary of each of the patient's sessions (through their schedules), oldest first. A plain
    ``def``: parsing every session's ticks runs in the thread pool, off the event loop."""
    rows = records.trends(session, patient_id)
    return PatientTrends(patient_id=patient_id, sessions=[TrendSession(**r) for r in rows])
