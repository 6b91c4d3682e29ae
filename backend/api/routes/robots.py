"""Robots: the live state stream of a robot's core for the dashboard, and its status.

The stream is Server-Sent Events (one ``data: <state message JSON>`` per event, at most LIVE_RATE_HZ,
a ``: keepalive`` comment every KEEPALIVE_S while the core is silent). The token is checked at the start
and again every TOKEN_RECHECK_S, each time with a short-lived database session, so an open stream holds
no database connection and ends within TOKEN_RECHECK_S (plus one period) of the token's revocation.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import AsyncIterator
from typing import Annotated

import anyio
from fastapi import APIRouter, Depends, HTTPException, Path, Request, status
from fastapi.responses import StreamingResponse
from sqlalchemy import select

from backend.crud.users import account_for_digest, user_for_token
from backend.deps import ReaderUser, bearer_token
from backend.security import token_digest
from controlcore import wire
from db.models import Schedule, Session

log = logging.getLogger("genu.robots")

router = APIRouter(prefix="/robots", tags=["robots"])

LIVE_RATE_HZ = 25.0
KEEPALIVE_S = 2.0
TOKEN_RECHECK_S = 0.5
"""How often an open stream checks its token again, in the database (not the token cache, which trusts an
entry for 5 s): a logout, a revocation or a deactivation, by the API or ``genu admin``, ends it within that."""
RobotId = Annotated[str, Path(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._-]+$")]


def known_robot(request: Request, robot: RobotId) -> str:
    """The robot, if it is one of the clinic's (``Settings.robot_ids``), else 404: the core link subscribes
    to a robot's state on first use and keeps it, so a name that is no robot must never get that far."""
    if robot not in request.app.state.settings.robot_ids:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"robot {robot!r}: not one of the clinic's robots")
    return robot


KnownRobot = Annotated[str, Depends(known_robot)]


def _reader(request: Request, token: str | None) -> str:
    """The request's token, checked; HTTPException 401 without a valid one."""
    if not token:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "not authenticated: send Authorization: Bearer <token>")
    with request.app.state.sessionmaker() as db:
        user = user_for_token(db, token)
        if user is None:
            raise HTTPException(status.HTTP_401_UNAUTHORIZED, "token: invalid or expired, log in again")
    return token


def _token_valid(request: Request, digest: str) -> bool:
    with request.app.state.sessionmaker() as db:
        return account_for_digest(db, digest) is not None


def _duration_s(request: Request, session_key: str) -> float | None:
    """The session's planned duration (its schedule's, speed scaling included), None if unknown."""
    with request.app.state.sessionmaker() as db:
        return db.scalar(
            select(Schedule.duration_s)
            .join(Session, Session.schedule_id == Schedule.id)
            .where(Session.session_key == session_key)
        )


@router.get("/{robot}/live", response_class=StreamingResponse)
async def live(request: Request, robot: RobotId, token: Annotated[str | None, Depends(bearer_token)]):
    """The core's state messages (``controlcore.wire.StateMessage``) plus ``time_left_s``, as SSE."""
    checked = await anyio.to_thread.run_sync(_reader, request, token)
    feed = request.app.state.core_link.live(known_robot(request, robot))

    async def encoded(count: int, payload: bytes) -> str:
        """The message as an SSE event with ``time_left_s``: made by the first stream to see it, shared by all
        (50 streams each decoding and encoding every message cost the event loop 50 times the work)."""
        if feed.event is not None and feed.event[0] == count:
            return feed.event[1]
        try:
            msg = wire.StateMessage.from_json(payload)
        except wire.WireError as exc:  # not a schema-1 state message: nothing is sent, the view goes stale
            if feed.event is None or feed.event[1]:  # said once per run of refused messages
                log.warning("robot %s: state message refused: %s", robot, exc)
            feed.event = (count, "")
            return ""
        key = msg.session
        if key and key not in feed.durations:
            feed.durations[key] = await anyio.to_thread.run_sync(_duration_s, request, key)
        total = feed.durations.get(key) if key else None
        progress = msg.progress if math.isfinite(msg.progress) else 0.0
        event = msg.to_dict()
        event["time_left_s"] = None if total is None else max(0.0, total * (1.0 - progress))
        text = f"data: {wire.encode(event).decode()}\n\n"
        feed.event = (count, text)
        return text

    digest = token_digest(checked)

    async def events() -> AsyncIterator[str]:
        last = 0
        quiet_s = 0.0
        period = 1.0 / LIVE_RATE_HZ
        checked_at = time.monotonic()
        while not await request.is_disconnected():
            if time.monotonic() - checked_at >= TOKEN_RECHECK_S:
                checked_at = time.monotonic()
                if not await anyio.to_thread.run_sync(_token_valid, request, digest):
                    return  # the token was revoked: the stream ends
            payload, count, _ = feed.latest()
            if payload is not None and count != last:
                last, quiet_s = count, 0.0
                if text := await encoded(count, payload):
                    yield text
            else:
                quiet_s += period
                if quiet_s >= KEEPALIVE_S:
                    quiet_s = 0.0
                    yield ": keepalive\n\n"
            await anyio.sleep(period)

    headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    return StreamingResponse(events(), media_type="text/event-stream", headers=headers)


@router.get("/{robot}/status")
def robot_status(request: Request, _: ReaderUser, robot: KnownRobot) -> dict:
    """The core's ``status`` reply (state, session, fault, ...); 503 when no core answers."""
    return request.app.state.core_link.command(robot, "status", timeout=1.0)


@router.get("/{robot}/state")
def robot_state(request: Request, _: ReaderUser, robot: KnownRobot) -> dict:
    """The latest state message received from the robot's core; 503 when none arrived in the last 1 s."""
    payload, _count, age_s = request.app.state.core_link.live(robot).latest()
    if payload is None or age_s > 1.0:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, f"robot {robot!r}: no state from its core")
    return wire.decode(payload)
