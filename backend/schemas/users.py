"""Accounts: create, update, public view (never the password hash)."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from backend import password_policy
from backend.password_policy import MAX_LENGTH, MIN_LENGTH
from backend.schemas.common import not_null

Role = Literal["admin", "therapist", "viewer"]
UserName = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._@-]+$")
_POLICY = f"at least {MIN_LENGTH} characters, two kinds or more, no control character, not a common password"
Password = Field(max_length=MAX_LENGTH, description=_POLICY)  # the policy's rules in its order, length too


def _check_password(v: str) -> str:
    if problem := password_policy.problem(v):
        raise ValueError(problem)
    return v


class UserCreate(BaseModel):
    name: str = UserName
    role: Role
    password: str = Password

    @field_validator("password")
    @classmethod
    def _policy(cls, v: str) -> str:
        return _check_password(v)


class UserUpdate(BaseModel):
    """Only the fields sent are changed."""

    role: Role | None = None
    active: bool | None = None
    password: str | None = Field(default=None, max_length=MAX_LENGTH, description=_POLICY)

    @field_validator("role", "active", "password")
    @classmethod
    def _not_null(cls, v, info):
        return not_null(v, info.field_name)

    @field_validator("password")
    @classmethod
    def _policy(cls, v: str | None) -> str | None:
        return None if v is None else _check_password(v)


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
