"""Exception handlers: domain errors to 404/409/413/422, and 422 messages that start with the field's name."""

from __future__ import annotations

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


async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
    detail = []
    for e in exc.errors():
        msg = str(e.get("msg", "invalid"))
        msg = msg.removeprefix("Value error, ")
        loc = list(e.get("loc", ()))
        detail.append({"loc": loc, "msg": f"{field_name(tuple(loc))}: {msg}", "type": e.get("type", "value_error")})
    return JSONResponse(status_code=status.HTTP_422_UNPROCESSABLE_CONTENT, content={"detail": detail})


async def _not_found(_: Request, exc: NotFound) -> JSONResponse:
    return JSONResponse(status_code=status.HTTP_404_NOT_FOUND, content={"detail": str(exc)})


async def _conflict(_: Request, exc: Conflict) -> JSONResponse:
    return JSONResponse(status_code=status.HTTP_409_CONFLICT, content={"detail": str(exc)})


async def _invalid(_: Request, exc: Invalid) -> JSONResponse:
    """The same shape as a request validation error: ``[{"loc": [source, field], "msg", "type"}]``."""
    detail = [{"loc": [exc.source, exc.field], "msg": str(exc), "type": "value_error"}]
    return JSONResponse(status_code=status.HTTP_422_UNPROCESSABLE_CONTENT, content={"detail": detail})


async def _too_large(_: Request, exc: TooLarge) -> JSONResponse:
    return JSONResponse(status_code=status.HTTP_413_CONTENT_TOO_LARGE, content={"detail": str(exc)})


async def _core_refused(_: Request, exc: CoreRefused) -> JSONResponse:
    return JSONResponse(status_code=status.HTTP_409_CONFLICT, content={"detail": str(exc)})


async def _core_unreachable(_: Request, exc: CoreUnreachable) -> JSONResponse:
    return JSONResponse(status_code=status.HTTP_503_SERVICE_UNAVAILABLE, content={"detail": str(exc)})


def install(app: FastAPI) -> None:
    app.add_exception_handler(CoreRefused, _core_refused)
    app.add_exception_handler(CoreUnreachable, _core_unreachable)
    app.add_exception_handler(RequestValidationError, _validation)
    app.add_exception_handler(NotFound, _not_found)
    app.add_exception_handler(Conflict, _conflict)
    app.add_exception_handler(Invalid, _invalid)
    app.add_exception_handler(TooLarge, _too_large)
