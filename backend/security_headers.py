"""The security headers of every response: the dashboard's Content-Security-Policy and its companions.

The dashboard (``web/static``) is ES modules and one stylesheet from its own origin, with no inline script,
no inline event handler and no inline style (``dom.h`` sets a ``style`` through the CSSOM, which CSP
allows); it embeds the live 3D view (``Settings.viewer_url``) in a frame, and nothing may frame it. The
API's JSON answers get the same headers: they are never a document to run or to frame.

FastAPI's ``/docs`` and ``/redoc`` pages load Swagger UI and ReDoc from a CDN with inline script: they
get no CSP (the other headers stay), rather than a policy that allows inline script.
"""

from __future__ import annotations

from urllib.parse import urlsplit

from starlette.types import ASGIApp, Message, Receive, Scope, Send

DOCS_PATHS = ("/docs", "/docs/oauth2-redirect", "/redoc")


def origin(url: str) -> str:
    """``scheme://host[:port]`` of ``url``."""
    parts = urlsplit(url)
    return f"{parts.scheme}://{parts.netloc}"


def content_security_policy(viewer_url: str | None) -> str:
    frame_src = origin(viewer_url) if viewer_url else "'none'"
    return "; ".join(
        (
            "default-src 'self'",
            "script-src 'self'",
            "style-src 'self'",
            "img-src 'self' data:",  # the page's empty icon is a data: URL
            "connect-src 'self'",
            f"frame-src {frame_src}",
            "frame-ancestors 'none'",
            "object-src 'none'",
            "base-uri 'none'",
            "form-action 'self'",
        )
    )


class SecurityHeaders:
    """Pure ASGI middleware adding the headers to every HTTP response that does not set them itself."""

    def __init__(self, app: ASGIApp, viewer_url: str | None) -> None:
        self.app = app
        common = {
            b"x-content-type-options": b"nosniff",
            b"x-frame-options": b"DENY",
            b"referrer-policy": b"no-referrer",
        }
        self._headers = [*common.items(), (b"content-security-policy", content_security_policy(viewer_url).encode())]
        self._docs_headers = list(common.items())

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        extra = self._docs_headers if scope["path"] in DOCS_PATHS else self._headers

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                present = {k.lower() for k, _ in headers}
                headers.extend((k, v) for k, v in extra if k not in present)
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)
