"""Schedules: a profile booked on a robot for a patient, with the controller's parameters."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from backend.schemas.common import Id, UtcDatetime, not_null
from db.base import utcnow

Gain = Annotated[float, Field(gt=0.0, le=0.1)]
Robot = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._-]+$", description="the robot's name")


class ScheduleParams(BaseModel):
    gain_adm: list[Gain] = Field(min_length=4, max_length=4, description="admittance gain per DOF, in (0, 0.1]")
    speed_scale: float = Field(ge=0.5, le=1.0, description="playback speed; the run lasts duration / speed_scale")


def _not_past(v: datetime | None) -> datetime | None:
    """Refuse a time in the past (``v`` is in UTC already)."""
    if v is not None and v < utcnow():
        raise ValueError("must not be in the past")
    return v


class ScheduleCreate(BaseModel):
    patient_id: Id
    profile_id: Id
    robot: str = Robot
    start: UtcDatetime = Field(description="ISO 8601 with an offset, not in the past")
    params: ScheduleParams

    @field_validator("start")
    @classmethod
    def _start(cls, v):
        return _not_past(v)


class ScheduleUpdate(BaseModel):
    """Only the fields sent are changed (patient and profile are fixed: book a new schedule instead)."""

    robot: str | None = Field(default=None, min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._-]+$")
    start: UtcDatetime | None = None
    params: ScheduleParams | None = None

    @field_validator("robot", "start", "params")
    @classmethod
    def _not_null(cls, v, info):
        return not_null(v, info.field_name)

    @field_validator("start")
    @classmethod
    def _start(cls, v):
        return _not_past(v)


class SchedulePublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    patient_id: int
    profile_id: int
    robot: str
    start: datetime
    end: datetime
    duration_s: float = Field(description="the run: round((rows - 1) / speed_scale) steps of the profile's dt_s")
    params: dict[str, Any]
    status: Literal["scheduled", "cancelled"]
    state: Literal["scheduled", "running", "done", "interrupted", "cancelled", "missed"] = Field(
        description="how the booking stands: its run open (running), finished (done), stopped, faulted or lost "
        "(interrupted); never run and its end passed (missed)"
    )
    session_id: int | None = Field(description="the booking's run (one booking, one run), null before it starts")
    created_by: int | None
    created_at: datetime
    updated_at: datetime
    cancelled_at: datetime | None


class SchedulesPublic(BaseModel):
    data: list[SchedulePublic]
    count: int
