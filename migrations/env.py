"""Alembic environment: the URL from the caller (``config.attributes['database_url']``, see
``backend.migrate``), else ``sqlalchemy.url`` from an ini, else ``backend.config.Settings``.
Batch mode on SQLite (ALTER TABLE is limited there)."""

from __future__ import annotations

from alembic import context
from sqlalchemy import make_url

import db.models  # noqa: F401  (registers the tables)
from db.base import Base
from db.engine import make_engine

config = context.config


def _url() -> str:
    url = config.attributes.get("database_url") or config.get_main_option("sqlalchemy.url")
    if not url:
        from backend.config import Settings

        url = Settings().database_url
    return url


def run_migrations() -> None:
    url = _url()
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            context.configure(
                connection=connection,
                target_metadata=Base.metadata,
                render_as_batch=make_url(url).get_backend_name() == "sqlite",
                compare_type=True,
            )
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    raise SystemExit("genu migrations run online only (they need a database URL)")
run_migrations()
