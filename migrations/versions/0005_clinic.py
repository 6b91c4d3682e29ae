"""The patient search key (accent- and case-free code and name) and retired profiles.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-18
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from db.search import search_key

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("patients") as batch:
        batch.add_column(sa.Column("search_key", sa.Text(), nullable=False, server_default=""))
    patients = sa.table("patients", sa.column("id"), sa.column("code"), sa.column("name"), sa.column("search_key"))
    conn = op.get_bind()
    for pid, code, name in conn.execute(sa.select(patients.c.id, patients.c.code, patients.c.name)).all():
        conn.execute(patients.update().where(patients.c.id == pid).values(search_key=search_key(code, name)))
    with op.batch_alter_table("patients") as batch:
        batch.alter_column("search_key", server_default=None)
    with op.batch_alter_table("profiles") as batch:
        batch.add_column(sa.Column("retired_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("profiles") as batch:
        batch.drop_column("retired_at")
    with op.batch_alter_table("patients") as batch:
        batch.drop_column("search_key")
