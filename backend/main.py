"""The FastAPI application: ``create_app(settings)``; migrations are applied when it starts."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import anyio
from fastapi import FastAPI

from backend import errors
from backend.api.main import api_routers
from backend.api.routes import health
from backend.api.routes.public_stop import StopLimiter
from backend.command_path import CommandPath
from backend.config import Settings
from backend.core_link import CoreLink
from backend.ingest import Ingestor
from backend.login_throttle import LoginThrottle
from backend.migrate import upgrade_to_head
from backend.plot_points import PlotCache
from backend.profile_cache import ProfileCache
from backend.rehearsal import Rehearsals
from backend.render_pool import RenderPool
from backend.request_guard import BodyGuard
from backend.security_headers import SecurityHeaders
from backend.token_cache import TokenCache
from db.engine import make_engine, make_sessionmaker
from web import dashboard

API_PREFIX = "/api/v1"
API_THREADS = 20
"""Worker threads for blocking work (plain ``def`` endpoints and dependencies, every database call):
anyio's default is 40. Under the GIL more threads add switching, not throughput; and the connection pool
holds as many connections (``pool_size``), so no thread waits for one, and none is opened and closed per
request under load (SQLAlchemy's default pool, 5 + 10 overflow, did both with 40 threads)."""
READ_THREADS = 4
"""Worker threads the ``async`` reads (``deps.in_thread``) hold at most, on a limiter of their own beside
``API_THREADS``'s. Under the GIL, threads
that all want it spend more CPU handing it over than running: with 50 clients saturating the API on
SQLite, 20 threads in reads cost 8.5 ms of CPU per request against 4.2 ms for 4 (and 3.7 for 2), and
served half the requests. The other blocking work (writes, starting a session on a core) keeps all of
``API_THREADS``, so slow writes or an unanswered core never hold up the reads. The session commands have a
path of their own (``backend.command_path``) and the exports, summaries and series their own processes
(``backend.render_pool``)."""
DB_POOL_OVERFLOW = 10
"""Connections beyond ``API_THREADS``, for the reads (``READ_THREADS``) and what runs outside the thread
pool (the ingestor, a session closed after its request): at most 30 connections to PostgreSQL."""


def create_app(settings: Settings | None = None) -> FastAPI:
    """The app for ``settings`` (default: ``Settings()`` from the environment). ``/healthz`` and
    ``/openapi.json`` at the root, everything else under ``/api/v1``."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await anyio.to_thread.run_sync(upgrade_to_head, settings.database_url)
        anyio.to_thread.current_default_thread_limiter().total_tokens = API_THREADS
        app.state.read_limiter = anyio.CapacityLimiter(READ_THREADS)
        engine = make_engine(settings.database_url, pool_size=API_THREADS, max_overflow=DB_POOL_OVERFLOW)
        app.state.engine = engine
        app.state.sessionmaker = make_sessionmaker(engine)
        link = app.state.core_link = CoreLink(settings)
        await anyio.to_thread.run_sync(link.open)
        app.state.command_path = CommandPath(settings.database_url)
        app.state.render_pool = RenderPool(settings.database_url)
        ingestor = Ingestor(app.state.sessionmaker, link)
        ingestor.start()  # resumes every incomplete session
        app.state.rehearsals = Rehearsals()
        try:
            yield
        finally:
            app.state.rehearsals.close()
            await anyio.to_thread.run_sync(ingestor.stop)
            await anyio.to_thread.run_sync(link.close)
            app.state.command_path.close()
            await anyio.to_thread.run_sync(app.state.render_pool.close)
            engine.dispose()

    app = FastAPI(title="genu clinic service", version="0.1.0", lifespan=lifespan)
    app.state.settings = settings
    app.state.token_cache = TokenCache()
    app.state.profile_cache = ProfileCache()
    app.state.plot_cache = PlotCache()
    app.state.login_throttle = LoginThrottle()
    app.state.stop_limiter = StopLimiter()
    errors.install(app)
    app.add_middleware(BodyGuard)
    app.add_middleware(SecurityHeaders, viewer_url=settings.viewer_url)
    app.include_router(health.router)
    for router in api_routers:
        app.include_router(router, prefix=API_PREFIX)
    dashboard.mount(app)
    return app
