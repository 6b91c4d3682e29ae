"""Schedules: any role reads, therapists book, change and cancel (DELETE cancels; nothing is removed)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from fastapi import APIRouter, Query, Request, status
from pydantic import TypeAdapter
from sqlalchemy import Connection

from backend.crud import schedules as crud
from backend.crud.errors import Invalid
from backend.deps import ReaderUser, SessionDep, TherapistUser, in_thread
from backend.schemas.common import DB_INT_MAX, Id, UtcDatetime
from backend.schemas.schedules import ScheduleCreate, SchedulePublic, SchedulesPublic, ScheduleUpdate

router = APIRouter(prefix="/schedules", tags=["schedules"])


_FIELDS = tuple(SchedulePublic.model_fields)
_PAGE = TypeAdapter(list[SchedulePublic])


def _page(
    conn: Connection,
    patient_id: int | None,
    robot: str | None,
    start_from: datetime | None,
    start_to: datetime | None,
    cancelled: bool,
    skip: int,
    limit: int,
) -> SchedulesPublic:
    rows, count = crud.list_schedules(
        conn, patient_id, robot, start_from, start_to, cancelled, skip, limit, fields=_FIELDS
    )
    return SchedulesPublic(data=_PAGE.validate_python(rows), count=count)


def _one(conn: Connection, schedule_id: int) -> SchedulePublic:
    return SchedulePublic.model_validate(crud.describe_schedule(conn, schedule_id, _FIELDS))


# The two reads are ``async``, their database work one hop to the thread pool (``deps.in_thread``).
@router.get("")
async def list_schedules(
    request: Request,
    _: ReaderUser,
    patient_id: Annotated[Id | None, Query()] = None,
    robot: Annotated[str | None, Query(max_length=64)] = None,
    start_from: Annotated[UtcDatetime | None, Query(alias="from", description="overlapping [from, to)")] = None,
    start_to: Annotated[UtcDatetime | None, Query(alias="to")] = None,
    cancelled: Annotated[bool, Query(description="include cancelled schedules")] = False,
    skip: Annotated[int, Query(ge=0, le=DB_INT_MAX)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> SchedulesPublic:
    if start_from is not None and start_to is not None and start_to <= start_from:
        raise Invalid("to", "to: must be after from", source="query")
    return await in_thread(request, _page, patient_id, robot, start_from, start_to, cancelled, skip, limit)


@router.post("", status_code=status.HTTP_201_CREATED)
def create_schedule(session: SessionDep, user: TherapistUser, body: ScheduleCreate) -> SchedulePublic:
    """409 naming the conflicting schedule when the robot is booked over [start, end + 5 min); 409 for an
    archived patient; 422 for an unknown patient or profile, or a profile outside the robot's limits."""
    s = crud.create_schedule(session, user, body.model_dump())
    return _one(session.connection(), s.id)


@router.get("/{schedule_id}")
async def get_schedule(request: Request, _: ReaderUser, schedule_id: Id) -> SchedulePublic:
    return await in_thread(request, _one, schedule_id)


@router.patch("/{schedule_id}")
def update_schedule(session: SessionDep, user: TherapistUser, schedule_id: Id, body: ScheduleUpdate) -> SchedulePublic:
    """``robot``, ``start`` and/or ``params`` (moving a booking); 409 once cancelled or run."""
    changes = body.model_dump(exclude_unset=True)
    crud.update_schedule(session, user, schedule_id, changes)
    return _one(session.connection(), schedule_id)


@router.delete("/{schedule_id}")
def cancel_schedule(session: SessionDep, user: TherapistUser, schedule_id: Id) -> SchedulePublic:
    """Cancels the schedule and returns it; 409 naming the session once it has been started."""
    crud.cancel_schedule(session, user, schedule_id)
    return _one(session.connection(), schedule_id)
