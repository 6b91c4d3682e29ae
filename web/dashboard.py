"""The clinician dashboard: a hand-written single-page app in ``web/static`` (HTML, CSS, ES modules; no build
step, nothing fetched from outside), served by the clinic backend next to its API."""

from __future__ import annotations

import os
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from starlette.responses import Response
from starlette.staticfiles import StaticFiles
from starlette.types import Scope

STATIC_DIR = Path(__file__).resolve().parent / "static"
"""index.html, app.css and js/*.js."""

_REVALIDATE = {"Cache-Control": "no-cache"}
# The page asks for an agent cluster of its own origin. Chromium then gives it a renderer process apart from the
# embedded 3D view, which is served from another port of the same host (the same site, and so by default the
# same process): the view's WebGL frames no longer hold up the page's main thread and its plots (headless
# software rendering here: the plots drew 6-13 frames/s sharing the view's process, 20-25 in their own).
_OWN_PROCESS = {"Origin-Agent-Cluster": "?1"}


class _RevalidatedFiles(StaticFiles):
    """StaticFiles whose answers the browser must revalidate (a cheap 304 by ETag): the modules have no
    version in their names, so a clinic screen picks up a new release on its next reload."""

    def file_response(
        self, full_path: str | os.PathLike[str], stat_result: os.stat_result, scope: Scope, status_code: int = 200
    ) -> Response:
        response = super().file_response(full_path, stat_result, scope, status_code)
        response.headers.update(_REVALIDATE)
        return response


def mount(app: FastAPI) -> None:
    """Serve the dashboard on ``app``: ``/`` is index.html and ``/static/*`` the files of STATIC_DIR.

    Neither appears in the OpenAPI schema: they are not part of the REST API.
    """
    index = STATIC_DIR / "index.html"

    @app.api_route("/", methods=["GET", "HEAD"], include_in_schema=False)
    def dashboard_index() -> FileResponse:
        return FileResponse(index, media_type="text/html", headers=_REVALIDATE | _OWN_PROCESS)

    app.mount("/static", _RevalidatedFiles(directory=STATIC_DIR), name="static")
