"""Sessions: therapists start a schedule's run on its robot and pause, resume, stop or e-stop it; any role
reads a session, its stored ticks, their summary and decimated series, and exports them. The core's refusal
is a 409 with its reason, no core a 503."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request, Response, status
from pydantic import TypeAdapter
from sqlalchemy import Connection

from backend.crud import sessions as crud
from backend.deps import CommandTherapist, ReaderUser, SessionDep, TherapistUser, in_thread
from backend.schemas.common import DB_INT_MAX, Id
from backend.schemas.sessions import (
    CommandReply,
    SessionCreate,
    SessionPublic,
    SessionSeries,
    SessionsPublic,
    SessionSummary,
    TicksPublic,
)
from controlcore.wire import LOG_COLUMNS

router = APIRouter(prefix="/sessions", tags=["sessions"])


@router.post("", status_code=status.HTTP_201_CREATED)
def create_session(request: Request, db: SessionDep, user: TherapistUser, body: SessionCreate) -> SessionPublic:
    """Sends ``load`` (the profile's tables resampled for params.speed_scale, dt_s, params.gain_adm) then
    ``start`` to the schedule's robot; 409 when the core refuses, 503 when no core answers."""
    s = crud.start_session(db, request.app.state.core_link, user, body.schedule_id)
    return SessionPublic.model_validate(s)


_FIELDS = tuple(SessionPublic.model_fields)
_PAGE = TypeAdapter(list[SessionPublic])


def _page(conn: Connection, schedule_id: int | None, skip: int, limit: int) -> SessionsPublic:
    rows, count = crud.list_sessions(conn, schedule_id, skip, limit, _FIELDS)
    return SessionsPublic(data=_PAGE.validate_python(rows), count=count)


def _one(conn: Connection, session_id: int) -> SessionPublic:
    return SessionPublic.model_validate(crud.describe_session(conn, session_id, _FIELDS))


# The two reads are ``async``, their database work one hop to the thread pool (``deps.in_thread``).
@router.get("")
async def list_sessions(
    request: Request,
    _: ReaderUser,
    schedule_id: Annotated[int | None, Query(ge=1, le=DB_INT_MAX)] = None,
    skip: Annotated[int, Query(ge=0, le=DB_INT_MAX)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> SessionsPublic:
    return await in_thread(request, _page, schedule_id, skip, limit)


@router.get("/{session_id}")
async def get_session(request: Request, _: ReaderUser, session_id: Id) -> SessionPublic:
    return await in_thread(request, _one, session_id)


@router.get("/{session_id}/ticks")
def get_ticks(
    db: SessionDep,
    _: ReaderUser,
    session_id: Id,
    start: Annotated[int, Query(alias="from", ge=0, le=DB_INT_MAX)] = 0,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
) -> TicksPublic:
    lines = crud.ticks(db, session_id, start, limit)
    return TicksPublic(columns=list(LOG_COLUMNS), start=start, rows=[ln.split(",") for ln in lines])


EXPORTS = {
    "csv": ("csv", "text/csv"),
    "json": ("json", "application/json"),
    "hdf5": ("h5", "application/x-hdf5"),
    "report": ("html", "text/html"),
}
"""format -> (file extension, media type)."""


# The routes below parse and plot thousands of ticks: in the render processes (``backend.render_pool``), so that
# neither the event loop nor the API's threads spend their CPU on it.
@router.get("/{session_id}/export")
async def export_session(
    request: Request,
    _: ReaderUser,
    session_id: Id,
    fmt: Annotated[Literal["csv", "json", "hdf5", "report"], Query(alias="format")],
) -> Response:
    """The session as a file (attachment ``genu-session-<id>.<csv|json|h5|html>``): CSV of LOG_COLUMNS,
    JSON ``{"session", "columns", "rows"}``, HDF5 (a dataset per quantity with ``units``) or an HTML report."""
    content = await request.app.state.render_pool.run(session_id, "export", fmt)
    ext, media_type = EXPORTS[fmt]
    disposition = f'attachment; filename="genu-session-{session_id}.{ext}"'
    return Response(content, media_type=media_type, headers={"Content-Disposition": disposition})


@router.get("/{session_id}/summary")
async def get_summary(request: Request, _: ReaderUser, session_id: Id) -> SessionSummary:
    return SessionSummary(**await request.app.state.render_pool.run(session_id, "summary", None))


@router.get("/{session_id}/series")
async def get_series(
    request: Request,
    _: ReaderUser,
    session_id: Id,
    points: Annotated[int, Query(ge=10, le=20_000, description="most samples returned")] = 2000,
) -> SessionSeries:
    return SessionSeries(**await request.app.state.render_pool.run(session_id, "series", points))


@router.post("/{session_id}/{verb}")
async def command(
    request: Request,
    user: CommandTherapist,
    session_id: Id,
    verb: Literal["pause", "resume", "stop", "estop"],
) -> CommandReply:
    """On the command path (``backend.command_path``): no read, export, report or live stream delays it."""
    return await request.app.state.command_path.forward(request.app.state.core_link, user, session_id, verb)
