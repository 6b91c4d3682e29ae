"""Request dependencies: the session, the settings, the current user and role checks.

Roles: ``admin`` manages accounts and reads the audit trail; ``therapist`` writes patients, profiles and
schedules (later sessions); ``viewer`` only reads. Patient, profile and schedule reads are open to all three.
No or a bad token gives 401; a valid token with the wrong role gives 403.

Every hop to the thread pool costs CPU (waking a worker thread, then the event loop), so the dependencies
that do no I/O are ``async`` and run on the event loop: making the session, the settings, the bearer
token, a token found in the token cache (``backend.token_cache``, ``app.state.token_cache``) and the role
check. Database calls never run there: a token lookup runs in the thread pool, and so does closing a
session that still holds a connection. The ``async`` reads take no session dependency: ``in_thread``
gives them a connection in the thread pool.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Annotated, TypeVar

import anyio
from fastapi import Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordBearer
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from backend import security
from backend.config import Settings
from backend.crud.users import account_for_digest
from backend.token_cache import Principal, TokenCache

T = TypeVar("T")

LOGIN_PATH = "/api/v1/auth/login"
_bearer = OAuth2PasswordBearer(tokenUrl=LOGIN_PATH, auto_error=False)


async def get_session(request: Request) -> AsyncIterator[Session]:
    """One session per request, closed (and any open transaction rolled back) at the end.

    Making a session does no I/O (it connects at its first query), so it is made on the event loop. At the
    end a session still in a transaction is closed in a worker thread (a rollback is a database call);
    one without (committed) holds no connection and is closed here."""
    session = request.app.state.sessionmaker()
    try:
        yield session
    finally:
        if session.in_transaction():
            # its own limiter, as FastAPI does for a generator's exit: a close waiting for a thread while
            # every thread waits for a pooled connection would deadlock
            await anyio.to_thread.run_sync(session.close, limiter=anyio.CapacityLimiter(1))
        else:
            session.close()


async def in_thread(request: Request, fn: Callable[..., T], *args: object) -> T:
    """``fn(conn, *args)`` in the thread pool, on a pooled ``Connection`` of its own, returned to the pool
    there. For the ``async`` reads, which take no ``SessionDep``: one hop to the thread pool for the whole
    request, where a plain ``def`` endpoint takes three (the endpoint, the validation of its return value,
    the session's close); no generator dependency to enter and leave (FastAPI's exit stack for it); and
    SQLAlchemy Core with no ORM session (whose begin and close cost as much as a short query). At most
    ``backend.main.READ_THREADS`` such reads run at once (``app.state.read_limiter``)."""
    engine: Engine = request.app.state.engine

    def run() -> T:
        with engine.connect() as conn:
            return fn(conn, *args)

    return await anyio.to_thread.run_sync(run, limiter=request.app.state.read_limiter)


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


UNAUTHENTICATED = "not authenticated: send Authorization: Bearer <token> (from POST /api/v1/auth/login)"


def _unauthorized(detail: str) -> HTTPException:
    return HTTPException(status.HTTP_401_UNAUTHORIZED, detail, headers={"WWW-Authenticate": "Bearer"})


async def bearer_token(token: Annotated[str | None, Depends(_bearer)]) -> str | None:
    """The request's bearer token, unchecked (for routes that check it without holding a session)."""
    return token


def _look_up(make_session: sessionmaker[Session], cache: TokenCache, digest: str) -> Principal | None:
    """The token's account from the database (a short session of its own), cached when found."""
    generation = cache.generation
    with make_session() as session:
        found = account_for_digest(session, digest)
    if found is None:
        return None
    principal, expires_at = found
    cache.put(digest, principal, expires_at, generation)
    return principal


async def _principal(
    request: Request,
    token: str | None,
    run: Callable[..., Awaitable[Principal | None]],
    make_session: sessionmaker[Session],
) -> Principal:
    if not token:
        raise _unauthorized(UNAUTHENTICATED)
    cache: TokenCache = request.app.state.token_cache
    digest = security.token_digest(token)
    user = cache.get(digest)
    if user is None:
        user = await run(_look_up, make_session, cache, digest)
    if user is None:
        raise _unauthorized("token: invalid or expired, log in again")
    return user


async def get_current_user(request: Request, token: Annotated[str | None, Depends(_bearer)]) -> Principal:
    """The active account holding this unexpired token: from the token cache (no database call, no thread)
    or else looked up in the thread pool."""
    return await _principal(request, token, anyio.to_thread.run_sync, request.app.state.sessionmaker)


async def command_therapist(request: Request, token: Annotated[str | None, Depends(_bearer)]) -> Principal:
    """A therapist, for the session commands: a token not in the cache is looked up on the command path's own
    threads (``backend.command_path``), never behind the thread pool's queue."""
    path = request.app.state.command_path
    user = await _principal(request, token, path.run, path.sessionmaker)
    if user.role != "therapist":
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"role {user.role!r} may not do this (needs therapist)")
    return user


CurrentUser = Annotated[Principal, Depends(get_current_user)]


def require_role(*roles: str) -> Callable[[Principal], Awaitable[Principal]]:
    """A dependency passing only users whose role is one of ``roles`` (else 403 naming the role)."""

    async def check(user: CurrentUser) -> Principal:
        if user.role not in roles:
            raise HTTPException(
                status.HTTP_403_FORBIDDEN, f"role {user.role!r} may not do this (needs {' or '.join(roles)})"
            )
        return user

    return check


AdminUser = Annotated[Principal, Depends(require_role("admin"))]
TherapistUser = Annotated[Principal, Depends(require_role("therapist"))]
CommandTherapist = Annotated[Principal, Depends(command_therapist)]
ReaderUser = Annotated[Principal, Depends(require_role("admin", "therapist", "viewer"))]
