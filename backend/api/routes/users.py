"""Accounts (admin only)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request, status

from backend import security
from backend.crud import users as crud
from backend.deps import AdminUser, SessionDep, bearer_token
from backend.schemas.common import DB_INT_MAX, Id
from backend.schemas.users import UserCreate, UserPublic, UsersPublic, UserUpdate

router = APIRouter(prefix="/users", tags=["users"])


@router.get("")
def list_users(
    session: SessionDep,
    _: AdminUser,
    skip: Annotated[int, Query(ge=0, le=DB_INT_MAX)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> UsersPublic:
    rows, count = crud.list_users(session, skip, limit)
    return UsersPublic(data=[UserPublic.model_validate(u) for u in rows], count=count)


@router.post("", status_code=status.HTTP_201_CREATED)
def create_user(session: SessionDep, admin: AdminUser, body: UserCreate) -> UserPublic:
    """409 ``name: already used by another user`` on a taken name."""
    return UserPublic.model_validate(crud.create_user(session, admin, body.name, body.role, body.password))


@router.get("/{user_id}")
def get_user(session: SessionDep, _: AdminUser, user_id: Id) -> UserPublic:
    return UserPublic.model_validate(crud.get_user(session, user_id))


@router.patch("/{user_id}")
def update_user(
    request: Request,
    session: SessionDep,
    admin: AdminUser,
    user_id: Id,
    body: UserUpdate,
    token: Annotated[str, Depends(bearer_token)],
) -> UserPublic:
    """Role, active flag and/or password. A new password or role, or a deactivation, ends the account's
    tokens at once (but the one sending this, when an admin changes its own account). 409 when it would
    leave no active admin."""
    changes = body.model_dump(exclude_unset=True)
    try:
        digest = security.token_digest(token)
        return UserPublic.model_validate(crud.update_user(session, admin, user_id, changes, digest))
    finally:  # the account's cached tokens: the next request sees the new role, or the revocation
        request.app.state.token_cache.forget_user(user_id)
