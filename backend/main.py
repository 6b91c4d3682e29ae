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
from backend.token_cache import TokenCache
from db.engine import make_engine, make_sessionmaker
from web import dashboard

API_PREFIX = "/api/v1"
API_THREADS = 20
"""Worker threads for blocking work (plain ``def`` endpoints and dependencies, every database call):
anyio's default is 40. Under the GIL more threads add switching, not throughput; and the connection pool
holds as many connections (``pool_size``), so no thread waits for one, and none is opened and closed per
request under load (SQLAlchemy's default pool, 5 + 10 overflow, did both with 40 threads)."""
DB_POOL_OVERFLOW = 10
"""Connections beyond ``API_THREADS``, for what runs outside the thread pool (the ingestor, a session
closed after its request): at most 30 connections to PostgreSQL."""


def create_app(settings: Settings | None = None) -> FastAPI:
    """The app for ``settings`` (default: ``Settings()`` from the environment). ``/healthz`` and
    ``/openapi.json`` at the root, everything else under ``/api/v1``."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await anyio.to_thread.run_sync(upgrade_to_head, settings.database_url)
        anyio.to_thread.current_default_thread_limiter().total_tokens = API_THREADS
        engine = make_engine(settings.database_url, pool_size=API_THREADS, max_overflow=DB_POOL_OVERFLOW)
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
    app.state.token_cache = TokenCache()
    errors.install(app)
    app.include_router(health.router)
    app.include_router(api_router, prefix=API_PREFIX)
    dashboard.mount(app)
    return app
