"""Sessions: therapists start a schedule's run on its robot and pause, resume, stop or e-stop it; any role
reads a session and its stored ticks. The core's refusal is a 409 with its reason, no core a 503."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request, status

from backend.crud import sessions as crud
from backend.deps import ReaderUser, SessionDep, TherapistUser
from backend.schemas.sessions import CommandReply, SessionCreate, SessionPublic, SessionsPublic, TicksPublic
from controlcore.wire import LOG_COLUMNS

router = APIRouter(prefix="/sessions", tags=["sessions"])


@router.post("", status_code=status.HTTP_201_CREATED)
def create_session(request: Request, db: SessionDep, user: TherapistUser, body: SessionCreate) -> SessionPublic:
    """Sends ``load`` (the profile's tables, dt_s, params.gain_adm) then ``start`` to the schedule's robot.
    422 for params.speed_scale != 1.0 (not supported by the core yet)."""
    s = crud.start_session(db, request.app.state.core_link, user, body.schedule_id)
    return SessionPublic.model_validate(s)


@router.get("")
def list_sessions(
    db: SessionDep,
    _: ReaderUser,
    schedule_id: Annotated[int | None, Query()] = None,
    skip: Annotated[int, Query(ge=0)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> SessionsPublic:
    rows, count = crud.list_sessions(db, schedule_id, skip, limit)
    return SessionsPublic(data=[SessionPublic.model_validate(s) for s in rows], count=count)


@router.get("/{session_id}")
def get_session(db: SessionDep, _: ReaderUser, session_id: int) -> SessionPublic:
    return SessionPublic.model_validate(crud.get_session(db, session_id))


@router.get("/{session_id}/ticks")
def get_ticks(
    db: SessionDep,
    _: ReaderUser,
    session_id: int,
    start: Annotated[int, Query(alias="from", ge=0)] = 0,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
) -> TicksPublic:
    lines = crud.ticks(db, session_id, start, limit)
    return TicksPublic(columns=list(LOG_COLUMNS), start=start, rows=[ln.split(",") for ln in lines])


@router.post("/{session_id}/{verb}")
def command(
    request: Request,
    db: SessionDep,
    user: TherapistUser,
    session_id: int,
    verb: Literal["pause", "resume", "stop", "estop"],
) -> CommandReply:
    s, reply = crud.forward(db, request.app.state.core_link, user, session_id, verb)
    return CommandReply(session=SessionPublic.model_validate(s), reply=reply)
