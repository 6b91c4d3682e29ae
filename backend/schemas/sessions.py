"""Sessions: a schedule run on its robot, and the stored lines of its log."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict


class SessionCreate(BaseModel):
    schedule_id: int


class SessionPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    schedule_id: int
    robot: str
    session_key: str
    state: str
    outcome: str | None
    fault: str | None
    started_at: datetime
    ended_at: datetime | None
    ticks_stored: int


class SessionsPublic(BaseModel):
    data: list[SessionPublic]
    count: int


class CommandReply(BaseModel):
    session: SessionPublic
    reply: dict


class TicksPublic(BaseModel):
    columns: list[str]
    start: int
    rows: list[list[str]]
