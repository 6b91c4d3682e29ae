"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response, status
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError

router = APIRouter(tags=["health"])


@router.get("/healthz")
def healthz(request: Request, response: Response) -> dict[str, str]:
    """``db``: "ok" when ``SELECT 1`` succeeds, else "unreachable" (and HTTP 503).

    ``core``: always "unknown" for now: the backend has no link to the control core yet (``core_link.py``
    comes with the sessions work), so its reachability is not checked.
    """
    try:
        with request.app.state.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        db = "ok"
    except SQLAlchemyError:
        db = "unreachable"
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
    return {"status": "ok" if db == "ok" else "degraded", "db": db, "core": "unknown"}
