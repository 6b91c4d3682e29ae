"""Patients: create, update (PATCH), public view, list."""

from __future__ import annotations

from datetime import date, datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, computed_field, field_validator

from backend.schemas.common import not_null
from backend.schemas.sessions import SessionSummary

Side = Literal["left", "right", "both"]
EARLIEST_BIRTH = date(1900, 1, 1)


def _check_birth(v: date | None) -> date | None:
    if v is not None and not (EARLIEST_BIRTH <= v <= date.today()):
        raise ValueError(f"must be between {EARLIEST_BIRTH.isoformat()} and today")
    return v


class PatientCreate(BaseModel):
    code: str = Field(min_length=1, max_length=32, pattern=r"^[A-Za-z0-9_-]+$", description="pseudonymous code")
    name: str = Field(min_length=1, max_length=128)
    date_of_birth: date
    side: Side = Field(description="the affected knee")
    notes: str = Field(default="", max_length=10_000)

    @field_validator("date_of_birth")
    @classmethod
    def _birth(cls, v):
        return _check_birth(v)


class PatientUpdate(BaseModel):
    """Only the fields sent are changed; ``archived`` false restores an archived patient."""

    code: str | None = Field(default=None, min_length=1, max_length=32, pattern=r"^[A-Za-z0-9_-]+$")
    name: str | None = Field(default=None, min_length=1, max_length=128)
    date_of_birth: date | None = None
    side: Side | None = None
    notes: str | None = Field(default=None, max_length=10_000)
    archived: bool | None = None

    @field_validator("code", "name", "date_of_birth", "side", "notes", "archived")
    @classmethod
    def _not_null(cls, v, info):
        return not_null(v, info.field_name)

    @field_validator("date_of_birth")
    @classmethod
    def _birth(cls, v):
        return _check_birth(v)


class PatientPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    code: str
    name: str
    date_of_birth: date
    side: Side
    notes: str
    created_at: datetime
    updated_at: datetime
    archived_at: datetime | None

    @computed_field  # type: ignore[prop-decorator]  # pydantic's documented idiom; mypy refuses any decorated property
    @property
    def archived(self) -> bool:
        return self.archived_at is not None


class PatientsPublic(BaseModel):
    data: list[PatientPublic]
    count: int = Field(description="matches in total (before skip/limit)")


class TrendSession(SessionSummary):
    started_at: datetime


class PatientTrends(BaseModel):
    """The patient's sessions, oldest first, each with its summary."""

    patient_id: int
    sessions: list[TrendSession]
