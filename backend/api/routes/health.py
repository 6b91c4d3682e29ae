"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response, status
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError

router = APIRouter(tags=["health"])


@router.get("/healthz")
def healthz(request: Request, response: Response) -> dict[str, str]:
    """``db``: "ok" when ``SELECT 1`` succeeds, else "unreachable" (and HTTP 503).

    ``core``: "up" when the default robot's core (``GENU_ROBOT``) answers a status query within 0.5 s,
    else "down" (informational: the HTTP status follows the database only).
    """
    try:
        with request.app.state.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        db = "ok"
    except SQLAlchemyError:
        db = "unreachable"
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
    return {"status": "ok" if db == "ok" else "degraded", "db": db, "core": request.app.state.core_link.core_status()}
