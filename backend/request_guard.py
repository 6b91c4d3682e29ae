"""What the API reads of a request before it knows who sent it.

FastAPI reads and parses a request's whole body before it runs a route's dependencies, the token check
among them: a 200 MB JSON body sent without a token was read (and the API grew by 580 MB) only to be
answered 401. So:

* a request with a body to a route that needs a bearer token (``deps.get_current_user``) but sends none
  is answered 401 before its body is read;
* bodies are capped (``MAX_BODY_BYTES``; a route taking files, the profile upload, sets a larger
  ``max_body_size`` on itself, which Starlette enforces there too): a larger declared ``Content-Length``
  is answered 413 before a byte is read, a chunked body once it passes the cap;
* a response sent before the request's body was read to its end closes the connection
  (``Connection: close``), so the rest of the body is not read only to be thrown away.
"""

from __future__ import annotations

from fastapi import HTTPException
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from backend.deps import UNAUTHENTICATED, get_current_user

MAX_BODY_BYTES = 1024 * 1024
"""Largest request body [bytes] outside the routes that set their own (JSON bodies, the login form)."""


def _needs_token(dependant: Dependant) -> bool:
    return any(d.call is get_current_user or _needs_token(d) for d in dependant.dependencies)


class BodyGuard:
    """Pure ASGI middleware: the cap, the early 401 and the ``Connection: close`` above.

    Both refusals are raised from the route's first read of the body: by then the router has chosen the
    route (``scope["route"]``), whose dependencies say whether it needs a token and whose ``max_body_size``
    (when set) replaces ``MAX_BODY_BYTES``. A route that never reads its body reads none of it."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        self._needs_token: dict[int, bool] = {}  # by id(route): routes are not hashable

    def _route_needs_token(self, route: APIRoute) -> bool:
        key = id(route)
        if key not in self._needs_token:
            self._needs_token[key] = _needs_token(route.dependant)
        return self._needs_token[key]

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        if "transfer-encoding" not in headers and headers.get("content-length", "0") in ("", "0"):
            await self.app(scope, receive, send)  # no body
            return
        token_sent = headers.get("authorization", "").lower().startswith("bearer ")
        try:
            declared = int(headers.get("content-length", "0"))
        except ValueError:
            declared = 0
        limit = MAX_BODY_BYTES
        started = body_read = False
        received = 0

        async def guarded_receive() -> Message:
            nonlocal started, body_read, received, limit
            if not started:
                started = True
                route = scope.get("route")
                if isinstance(route, APIRoute):
                    if not token_sent and self._route_needs_token(route):
                        raise HTTPException(401, UNAUTHENTICATED, headers={"WWW-Authenticate": "Bearer"})
                    limit = getattr(route, "max_body_size", None) or MAX_BODY_BYTES
                if declared > limit:
                    raise _too_large(limit)
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise _too_large(limit)
            if message["type"] != "http.request" or not message.get("more_body", False):
                body_read = True
            return message

        async def send_closing(message: Message) -> None:
            if message["type"] == "http.response.start" and not body_read:
                message = {**message, "headers": [*message.get("headers", []), (b"connection", b"close")]}
            await send(message)

        await self.app(scope, guarded_receive, send_closing)


def _too_large(limit: int) -> HTTPException:
    return HTTPException(413, f"request body: larger than {limit:,} bytes")
