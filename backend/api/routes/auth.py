"""Login (OAuth2 password form), logout (revokes the token) and the current account."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordRequestForm

from backend import security
from backend.crud import users as crud
from backend.deps import CurrentUser, SessionDep, SettingsDep, bearer_token
from backend.login_throttle import LoginThrottle
from backend.schemas.auth import Token
from backend.schemas.users import UserPublic

router = APIRouter(prefix="/auth", tags=["auth"])


@router.post("/login")
def login(
    request: Request, session: SessionDep, settings: SettingsDep, form: Annotated[OAuth2PasswordRequestForm, Depends()]
) -> Token:
    """Form fields ``username`` and ``password``; 401 if wrong or the account is inactive; 429 with
    ``Retry-After`` after 5 failures in a minute for the account or from the client (``login_throttle``).
    Every refused login is audited (``login_failed``, with the client's address and why)."""
    throttle: LoginThrottle = request.app.state.login_throttle
    client = request.client.host if request.client else "unknown"
    wait_s = throttle.retry_after_s(form.username, client)
    if wait_s is not None:
        crud.record_failed_login(session, form.username, client, "throttled")
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            f"too many failed logins for this account or from this address: try again in {wait_s} s",
            headers={"Retry-After": str(wait_s)},
        )
    result = crud.login(session, form.username, form.password, settings.token_ttl_s)
    if result is None:
        throttle.failed(form.username, client)
        crud.record_failed_login(session, form.username, client, "credentials")
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "username or password: incorrect (or the account is inactive)",
            headers={"WWW-Authenticate": "Bearer"},
        )
    throttle.succeeded(form.username)
    token, row = result
    return Token(access_token=token, expires_at=row.expires_at)


@router.get("/me")
async def me(user: CurrentUser) -> UserPublic:
    """The account holding the token (any role)."""
    return UserPublic.model_validate(user)  # no I/O (the account is at hand): on the event loop


@router.post("/logout", status_code=status.HTTP_204_NO_CONTENT)
def logout(
    request: Request, session: SessionDep, user: CurrentUser, token: Annotated[str, Depends(bearer_token)]
) -> None:
    """Revokes the token sent (the account's other tokens stay valid); it is a 401 from then on."""
    # token is set: CurrentUser has refused a request without one
    try:
        crud.logout(session, user, token)
    finally:
        request.app.state.token_cache.forget_token(security.token_digest(token))
