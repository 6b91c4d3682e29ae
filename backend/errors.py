"""Exception handlers: domain errors to 404/409/413/422, and 422 messages that start with the field's name."""

from __future__ import annotations

from collections.abc import Awaitable, Callable

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from backend.core_link import CoreUnreachable
from backend.crud.errors import Conflict, Invalid, NotFound, TooLarge
from backend.crud.sessions import CoreRefused

_SOURCES = ("body", "query", "path", "header", "cookie")


def field_name(loc: tuple) -> str:
    """``('body', 'date_of_birth')`` -> ``date_of_birth``; nested parts joined with dots."""
    parts = [str(p) for p in loc]
    if len(parts) > 1 and parts[0] in _SOURCES:
        parts = parts[1:]
    return ".".join(parts)


# Starlette types every handler as taking an Exception: each is registered for its class only (install).
Handler = Callable[[Request, Exception], Awaitable[JSONResponse]]


async def _validation(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    detail = []
    for e in exc.errors():
        msg = str(e.get("msg", "invalid"))
        msg = msg.removeprefix("Value error, ")
        loc = list(e.get("loc", ()))
        detail.append({"loc": loc, "msg": f"{field_name(tuple(loc))}: {msg}", "type": e.get("type", "value_error")})
    return JSONResponse(status_code=status.HTTP_422_UNPROCESSABLE_CONTENT, content={"detail": detail})


async def _invalid(_: Request, exc: Exception) -> JSONResponse:
    """The same shape as a request validation error: ``[{"loc": [source, field], "msg", "type"}]``."""
    assert isinstance(exc, Invalid)
    detail = [{"loc": [exc.source, exc.field], "msg": str(exc), "type": "value_error"}]
    return JSONResponse(status_code=status.HTTP_422_UNPROCESSABLE_CONTENT, content={"detail": detail})


def _detail(status_code: int) -> Handler:
    """A handler answering ``status_code`` with the exception's message as ``detail``."""

    async def handler(_: Request, exc: Exception) -> JSONResponse:
        return JSONResponse(status_code=status_code, content={"detail": str(exc)})

    return handler


def install(app: FastAPI) -> None:
    app.add_exception_handler(CoreRefused, _detail(status.HTTP_409_CONFLICT))
    app.add_exception_handler(CoreUnreachable, _detail(status.HTTP_503_SERVICE_UNAVAILABLE))
    app.add_exception_handler(RequestValidationError, _validation)
    app.add_exception_handler(NotFound, _detail(status.HTTP_404_NOT_FOUND))
    app.add_exception_handler(Conflict, _detail(status.HTTP_409_CONFLICT))
    app.add_exception_handler(Invalid, _invalid)
    app.add_exception_handler(TooLarge, _detail(status.HTTP_413_CONTENT_TOO_LARGE))
