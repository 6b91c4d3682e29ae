"""Accounts: create, update, public view (never the password hash)."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from backend.schemas.common import not_null
from backend.security import MIN_PASSWORD_LENGTH

Role = Literal["admin", "therapist", "viewer"]
UserName = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._@-]+$")
Password = Field(min_length=MIN_PASSWORD_LENGTH, max_length=256)


class UserCreate(BaseModel):
    name: str = UserName
    role: Role
    password: str = Password


class UserUpdate(BaseModel):
    """Only the fields sent are changed."""

    role: Role | None = None
    active: bool | None = None
    password: str | None = Field(default=None, min_length=MIN_PASSWORD_LENGTH, max_length=256)

    @field_validator("role", "active", "password")
    @classmethod
    def _not_null(cls, v, info):
        return not_null(v, info.field_name)


class UserPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    role: Role
    active: bool
    created_at: datetime


class UsersPublic(BaseModel):
    data: list[UserPublic]
    count: int
