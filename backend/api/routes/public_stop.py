"""The STOP that needs no login: which robots are moving (names and states only, no patient data) and an
e-stop of one of them, for the login page and a fresh tab. Stopping is always allowed, so no token is asked
for; each stop is audited with the client's address, and an address is limited to STOPS_PER_WINDOW stops
per WINDOW_S (the first press always goes through: the limit only stops a flood of commands to the core).
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque

from fastapi import APIRouter, HTTPException, Request, status
from pydantic import BaseModel
from sqlalchemy import select, update

from backend.api.routes.robots import RobotId
from db.models import AuditEntry, Session

router = APIRouter(prefix="/robots", tags=["robots"])

MOVING_STATES = ("approaching", "running", "paused", "stopping")
"""The core's states in which the robot holds or moves the patient's leg (``controlcore.service.MOVING``)."""
FRESH_S = 1.0  # a state message older than this says nothing about now
STOPS_PER_WINDOW = 5
WINDOW_S = 10.0
PUBLIC_ACTOR = "public stop"


class MovingRobot(BaseModel):
    robot: str
    state: str


class MovingRobots(BaseModel):
    data: list[MovingRobot]


class PublicStopReply(BaseModel):
    robot: str
    ok: bool
    state: str | None
    reason: str | None = None


class StopLimiter:
    """At most ``limit`` calls per ``window_s`` per client address (a sliding window of call times)."""

    def __init__(self, limit: int = STOPS_PER_WINDOW, window_s: float = WINDOW_S) -> None:
        self.limit, self.window_s = limit, window_s
        self._calls: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def retry_after_s(self, client: str) -> float:
        """0 and the call counted when ``client`` may call now, else how long until it may."""
        now = time.monotonic()
        with self._lock:
            for key in [k for k, q in self._calls.items() if q and now - q[-1] > self.window_s]:
                del self._calls[key]  # forget idle addresses: the table stays small
            calls = self._calls.setdefault(client, deque())
            while calls and now - calls[0] > self.window_s:
                calls.popleft()
            if len(calls) >= self.limit:
                return self.window_s - (now - calls[0])
            calls.append(now)
            return 0.0


def _live_state(request: Request, robot: str) -> str | None:
    try:
        payload, _count, age_s = request.app.state.core_link.live(robot).latest()
    except Exception:  # no Zenoh session yet: nothing is known to move
        return None
    if payload is None or age_s > FRESH_S:
        return None
    return json.loads(payload).get("state")


@router.get("/moving")
def moving_robots(request: Request) -> MovingRobots:
    """The configured robots whose core reports a moving state now (no login needed)."""
    out = []
    for robot in request.app.state.settings.robot_ids:
        state = _live_state(request, robot)
        if state in MOVING_STATES:
            out.append(MovingRobot(robot=robot, state=state))
    return MovingRobots(data=out)


@router.post("/{robot}/estop-public")
def public_estop(request: Request, robot: RobotId) -> PublicStopReply:
    """E-stop ``robot`` (one of the configured robots) without a login; 429 beyond the address's limit."""
    if robot not in request.app.state.settings.robot_ids:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"robot: no robot {robot!r} in this clinic")
    client = request.client.host if request.client else "unknown"
    wait_s = request.app.state.stop_limiter.retry_after_s(client)
    if wait_s > 0:
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            f"too many stops from {client}: the robot has been sent a stop already; retry in {wait_s:.0f} s",
            headers={"Retry-After": str(max(1, round(wait_s)))},
        )
    reply = request.app.state.core_link.command(robot, "estop")
    state = reply.get("state")
    with request.app.state.sessionmaker() as db:
        open_id = db.scalar(
            select(Session.id).where(Session.robot == robot, Session.outcome.is_(None)).order_by(Session.id.desc())
        )
        if open_id is not None and reply.get("ok") and state:
            db.execute(update(Session).where(Session.id == open_id).values(state=state))
        db.add(
            AuditEntry(
                user_id=None,
                actor=f"{PUBLIC_ACTOR} {client}"[:64],
                action="estop",
                entity="session" if open_id is not None else "robot",
                entity_id=open_id,
                before=None,
                after={"robot": robot, "client": client, "ok": bool(reply.get("ok")), "state": state},
            )
        )
        db.commit()
    return PublicStopReply(robot=robot, ok=bool(reply.get("ok")), state=state, reason=reply.get("reason"))
