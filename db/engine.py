"""Engines and sessions. SQLite gets foreign keys on, cross-thread use (the API's thread pool), a busy
timeout and memory-mapped reads; PostgreSQL goes through psycopg 3 (``postgresql+psycopg://``) with
pre-ping."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, make_url
from sqlalchemy.orm import Session, sessionmaker

from db import private_files

SQLITE_BUSY_TIMEOUT_S = 30.0
SQLITE_MMAP_BYTES = 256 * 1024 * 1024
"""How much of a SQLite file is read through a memory map (shared by every connection) rather than copied
into each connection's own page cache (2 MB by default). A list of profiles reads past each profile's
tables (150 KB for the lab's T1, in overflow pages): with 20 of them the cache was too small and each
GET /profiles copied 3 MB anew, about 1.2 ms of the query's 1.3 ms."""
POOL_SIZE = 5
MAX_OVERFLOW = 10
"""SQLAlchemy's defaults: connections kept open, and opened beyond them when needed (closed again on return
to a full pool). The API passes larger figures (``backend.main``)."""


def _sqlite_on_connect(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute(f"PRAGMA mmap_size={SQLITE_MMAP_BYTES}")
    cursor.close()


def make_engine(url: str, pool_size: int = POOL_SIZE, max_overflow: int = MAX_OVERFLOW) -> Engine:
    """An engine for ``url``; for a SQLite file, its folder is created if missing (700) and the file is made
    600 (``db.private_files``). ``pool_size`` and
    ``max_overflow`` size the connection pool (not for an in-memory SQLite database, which has none)."""
    parsed = make_url(url)
    pool = {"pool_size": pool_size, "max_overflow": max_overflow}
    if parsed.get_backend_name() == "sqlite":
        connect_args = {"check_same_thread": False, "timeout": SQLITE_BUSY_TIMEOUT_S}
        if parsed.database and parsed.database != ":memory:":
            path = Path(parsed.database).expanduser()
            private_files.make_dirs(path.parent)
            private_files.touch(path)  # 600 before SQLite writes (its journal and WAL files take its mode)
        else:
            pool = {}
        engine = create_engine(url, connect_args=connect_args, **pool)
        event.listen(engine, "connect", _sqlite_on_connect)
        return engine
    return create_engine(url, pool_pre_ping=True, **pool)


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded attributes after commit (the API serialises after committing)."""
    return sessionmaker(engine, expire_on_commit=False)
