"""The resource routers mounted under ``/api/v1``, in the order of the OpenAPI schema.

Each is included in the app itself (``backend.main``), not through one router of them all: FastAPI matches
a request at every level of nesting again, so the extra level cost a scan of every route for each
request (about a tenth of a read's server time).
"""

from __future__ import annotations

from backend.api.routes import (
    audit,
    auth,
    config,
    patients,
    profiles,
    public_stop,
    rehearsals,
    robots,
    schedules,
    sessions,
    users,
)

api_routers = (
    auth.router,
    users.router,
    patients.router,
    profiles.router,
    schedules.router,
    sessions.router,
    rehearsals.router,
    public_stop.router,
    robots.router,
    config.router,
    audit.router,
)
