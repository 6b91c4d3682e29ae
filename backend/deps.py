"""Request dependencies: the session, the settings, the current user and role checks.

Roles: ``admin`` manages accounts and reads the audit trail; ``therapist`` writes patients, profiles and
schedules (later sessions); ``viewer`` only reads. Patient, profile and schedule reads are open to all three.
No or a bad token gives 401; a valid token with the wrong role gives 403.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordBearer
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.crud.users import user_for_token
from db.models import User

LOGIN_PATH = "/api/v1/auth/login"
_bearer = OAuth2PasswordBearer(tokenUrl=LOGIN_PATH, auto_error=False)


def get_session(request: Request) -> Iterator[Session]:
    """One session per request, closed (and any open transaction rolled back) at the end."""
    with request.app.state.sessionmaker() as session:
        yield session


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def _unauthorized(detail: str) -> HTTPException:
    return HTTPException(status.HTTP_401_UNAUTHORIZED, detail, headers={"WWW-Authenticate": "Bearer"})


def bearer_token(token: Annotated[str | None, Depends(_bearer)]) -> str | None:
    """The request's bearer token, unchecked (for routes that check it without holding a session)."""
    return token


def get_current_user(session: SessionDep, token: Annotated[str | None, Depends(_bearer)]) -> User:
    if not token:
        raise _unauthorized("not authenticated: send Authorization: Bearer <token> (from POST /api/v1/auth/login)")
    user = user_for_token(session, token)
    if user is None:
        raise _unauthorized("token: invalid or expired, log in again")
    return user


CurrentUser = Annotated[User, Depends(get_current_user)]


def require_role(*roles: str) -> Callable[[User], User]:
    """A dependency passing only users whose role is one of ``roles`` (else 403 naming the role)."""

    def check(user: CurrentUser) -> User:
        if user.role not in roles:
            raise HTTPException(
                status.HTTP_403_FORBIDDEN, f"role {user.role!r} may not do this (needs {' or '.join(roles)})"
            )
        return user

    return check


AdminUser = Annotated[User, Depends(require_role("admin"))]
TherapistUser = Annotated[User, Depends(require_role("therapist"))]
ReaderUser = Annotated[User, Depends(require_role("admin", "therapist", "viewer"))]
