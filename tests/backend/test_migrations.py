"""Migrations apply from empty to head and back to base, and match the models; model constraints hold."""

from __future__ import annotations

from datetime import UTC, date, datetime, timedelta, timezone

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect, select
from sqlalchemy.exc import IntegrityError

from backend.migrate import downgrade_to_base, upgrade_to_head
from db import Base, Patient, User, make_engine, make_sessionmaker

TABLES = {"users", "api_tokens", "audit_entries", "patients", "profiles", "schedules", "sessions", "session_ticks"}


def _tables(url: str) -> set[str]:
    engine = make_engine(url)
    try:
        return set(inspect(engine).get_table_names()) - {"alembic_version"}
    finally:
        engine.dispose()


def test_upgrade_to_head_then_downgrade_to_base(database_url):
    assert _tables(database_url) == set()
    upgrade_to_head(database_url)
    assert _tables(database_url) == TABLES
    upgrade_to_head(database_url)  # idempotent
    downgrade_to_base(database_url)
    assert _tables(database_url) == set()
    upgrade_to_head(database_url)
    assert _tables(database_url) == TABLES


def test_migrations_match_the_models(database_url):
    upgrade_to_head(database_url)
    engine = make_engine(database_url)
    try:
        with engine.connect() as conn:
            ctx = MigrationContext.configure(conn, opts={"compare_type": True})
            assert compare_metadata(ctx, Base.metadata) == []
    finally:
        engine.dispose()


@pytest.fixture
def session(database_url):
    upgrade_to_head(database_url)
    engine = make_engine(database_url)
    with make_sessionmaker(engine)() as s:
        yield s
    engine.dispose()


def _patient(code: str) -> Patient:
    return Patient(code=code, name="A B", date_of_birth=date(1970, 1, 2), side="left")


def test_patient_code_is_unique(session):
    session.add(_patient("P-1"))
    session.commit()
    session.add(_patient("P-1"))
    with pytest.raises(IntegrityError):
        session.commit()
    session.rollback()
    assert session.scalars(select(Patient.code)).all() == ["P-1"]


def test_user_name_is_unique_and_role_is_checked(session):
    session.add(User(name="ana", role="admin", password_hash="x"))
    session.commit()
    session.add(User(name="ana", role="viewer", password_hash="x"))
    with pytest.raises(IntegrityError):
        session.commit()
    session.rollback()
    session.add(User(name="bob", role="root", password_hash="x"))
    with pytest.raises(IntegrityError):
        session.commit()
    session.rollback()


def test_side_is_checked(session):
    p = _patient("P-2")
    p.side = "middle"
    session.add(p)
    with pytest.raises(IntegrityError):
        session.commit()
    session.rollback()


def test_timestamps_are_aware_utc_and_naive_ones_are_refused(session):
    p = _patient("P-3")
    p.archived_at = datetime(2026, 1, 1, 12, 0, tzinfo=timezone(timedelta(hours=2)))
    session.add(p)
    session.commit()
    session.expire_all()
    got = session.get(Patient, p.id)
    assert got.created_at.tzinfo is UTC
    assert got.archived_at == datetime(2026, 1, 1, 10, 0, tzinfo=UTC)
    got.archived_at = datetime(2026, 1, 1)
    with pytest.raises(Exception, match="timezone-aware"):
        session.commit()
    session.rollback()


def test_foreign_keys_are_enforced(session):
    from db import ApiToken

    session.add(ApiToken(token_hash="0" * 64, user_id=424242, expires_at=datetime(2030, 1, 1, tzinfo=UTC)))
    with pytest.raises(IntegrityError):
        session.commit()
    session.rollback()


def test_the_clinic_migration_fills_the_search_key_of_existing_patients(database_url):
    """Patients stored before 0005 get their accent-free search key from the migration."""
    from alembic import command

    from backend.migrate import alembic_config

    cfg = alembic_config(database_url)
    command.upgrade(cfg, "0004")
    engine = make_engine(database_url)
    try:
        with engine.begin() as conn:
            conn.exec_driver_sql(
                "INSERT INTO patients (code, name, date_of_birth, side, notes, created_at, updated_at) "
                "VALUES ('P-Ø', 'Søren Ñúñez-O''Brien', '1970-01-02', 'left', '', '2026-01-01', '2026-01-01')"
            )
        command.upgrade(cfg, "head")
        with engine.connect() as conn:
            assert conn.exec_driver_sql("SELECT search_key FROM patients").scalar() == "p-o\nsoren nunez-o'brien"
        command.downgrade(cfg, "0004")
        with engine.connect() as conn:
            assert "search_key" not in {c["name"] for c in inspect(conn).get_columns("patients")}
    finally:
        engine.dispose()
