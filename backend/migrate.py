"""Alembic, configured in code: no alembic.ini is needed.

The scripts live in ``migrations/`` at the repository root, found relative to this package (the project is
installed editable, so ``backend/`` stays in the repository). ``migrations/alembic.ini`` exists only for
running the ``alembic`` command by hand.
"""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config

MIGRATIONS_DIR = Path(__file__).resolve().parent.parent / "migrations"


def alembic_config(database_url: str) -> Config:
    """An Alembic config for ``database_url``: the URL travels in ``attributes`` (no ini interpolation)."""
    if not (MIGRATIONS_DIR / "env.py").is_file():
        raise RuntimeError(f"the migrations folder is missing: {MIGRATIONS_DIR}")
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.attributes["database_url"] = database_url
    return cfg


def upgrade_to_head(database_url: str) -> None:
    """Apply every pending migration (a no-op when the database is current)."""
    command.upgrade(alembic_config(database_url), "head")


def downgrade_to_base(database_url: str) -> None:
    """Undo every migration (tests and development only)."""
    command.downgrade(alembic_config(database_url), "base")
