"""The FastAPI application: ``create_app(settings)``; migrations are applied when it starts."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import anyio
from fastapi import FastAPI

from backend import errors
from backend.api.main import api_router
from backend.api.routes import health
from backend.config import Settings
from backend.core_link import CoreLink
from backend.ingest import Ingestor
from backend.migrate import upgrade_to_head
from backend.rehearsal import Rehearsals
from db.engine import make_engine, make_sessionmaker
from web import dashboard

API_PREFIX = "/api/v1"


def create_app(settings: Settings | None = None) -> FastAPI:
    """The app for ``settings`` (default: ``Settings()`` from the environment). ``/healthz`` and
    ``/openapi.json`` at the root, everything else under ``/api/v1``."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await anyio.to_thread.run_sync(upgrade_to_head, settings.database_url)
        engine = make_engine(settings.database_url)
        app.state.engine = engine
        app.state.sessionmaker = make_sessionmaker(engine)
        link = app.state.core_link = CoreLink(settings)
        await anyio.to_thread.run_sync(link.open)
        ingestor = Ingestor(app.state.sessionmaker, link)
        ingestor.start()  # resumes every incomplete session
        app.state.rehearsals = Rehearsals()
        try:
            yield
        finally:
            app.state.rehearsals.close()
            await anyio.to_thread.run_sync(ingestor.stop)
            await anyio.to_thread.run_sync(link.close)
            engine.dispose()

    app = FastAPI(title="genu clinic service", version="0.1.0", lifespan=lifespan)
    app.state.settings = settings
    errors.install(app)
    app.include_router(health.router)
    app.include_router(api_router, prefix=API_PREFIX)
    dashboard.mount(app)
    return app
