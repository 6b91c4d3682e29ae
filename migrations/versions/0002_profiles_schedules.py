"""Exercise profiles (immutable, versioned by name) and schedules.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

TS = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "profiles",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(128), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("patient_id", sa.Integer(), nullable=True),
        sa.Column("rows", sa.Integer(), nullable=False),
        sa.Column("dt_s", sa.Float(), nullable=False),
        sa.Column("position", sa.LargeBinary(), nullable=False),
        sa.Column("force", sa.LargeBinary(), nullable=True),
        sa.Column("feasibility", sa.JSON(), nullable=False),
        sa.Column("created_by", sa.Integer(), nullable=True),
        sa.Column("created_at", TS, nullable=False),
        sa.CheckConstraint("version >= 1", name="ck_profiles_version"),
        sa.CheckConstraint("rows >= 1", name="ck_profiles_rows"),
        sa.CheckConstraint("dt_s > 0", name="ck_profiles_dt_s"),
        sa.ForeignKeyConstraint(
            ["patient_id"], ["patients.id"], name="fk_profiles_patient_id_patients", ondelete="RESTRICT"
        ),
        sa.ForeignKeyConstraint(["created_by"], ["users.id"], name="fk_profiles_created_by_users", ondelete="SET NULL"),
        sa.PrimaryKeyConstraint("id", name="pk_profiles"),
        sa.UniqueConstraint("name", "version", name="uq_profiles_name_version"),
    )
    op.create_index("ix_profiles_name", "profiles", ["name"])
    op.create_index("ix_profiles_patient_id", "profiles", ["patient_id"])
    op.create_table(
        "schedules",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("patient_id", sa.Integer(), nullable=False),
        sa.Column("profile_id", sa.Integer(), nullable=False),
        sa.Column("robot", sa.String(64), nullable=False),
        sa.Column("start", TS, nullable=False),
        sa.Column("end", TS, nullable=False),
        sa.Column("blocked_until", TS, nullable=False),
        sa.Column("duration_s", sa.Float(), nullable=False),
        sa.Column("params", sa.JSON(), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("created_by", sa.Integer(), nullable=True),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("updated_at", TS, nullable=False),
        sa.Column("cancelled_at", TS, nullable=True),
        sa.CheckConstraint("status IN ('scheduled', 'cancelled')", name="ck_schedules_status"),
        sa.ForeignKeyConstraint(
            ["patient_id"], ["patients.id"], name="fk_schedules_patient_id_patients", ondelete="RESTRICT"
        ),
        sa.ForeignKeyConstraint(
            ["profile_id"], ["profiles.id"], name="fk_schedules_profile_id_profiles", ondelete="RESTRICT"
        ),
        sa.ForeignKeyConstraint(
            ["created_by"], ["users.id"], name="fk_schedules_created_by_users", ondelete="SET NULL"
        ),
        sa.PrimaryKeyConstraint("id", name="pk_schedules"),
    )
    op.create_index("ix_schedules_patient_id", "schedules", ["patient_id"])
    op.create_index("ix_schedules_profile_id", "schedules", ["profile_id"])
    op.create_index("ix_schedules_robot", "schedules", ["robot"])
    op.create_index("ix_schedules_start", "schedules", ["start"])


def downgrade() -> None:
    for ix in ("ix_schedules_start", "ix_schedules_robot", "ix_schedules_profile_id", "ix_schedules_patient_id"):
        op.drop_index(ix, table_name="schedules")
    op.drop_table("schedules")
    op.drop_index("ix_profiles_patient_id", table_name="profiles")
    op.drop_index("ix_profiles_name", table_name="profiles")
    op.drop_table("profiles")
