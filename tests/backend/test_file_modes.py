"""Patients' data on disk only for its owner, whatever the umask: the SQLite database (and its journal)
600 in new folders 700, and the cores' session logs 600 in folders 700."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from backend.migrate import upgrade_to_head
from controlcore.sessionlog import SessionLog
from db.engine import make_engine


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture(params=[0o000, 0o022], ids=["umask-000", "umask-022"])
def umask(request: pytest.FixtureRequest) -> Iterator[int]:
    old = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(old)


def test_a_new_sqlite_database_is_600_in_new_folders_700(tmp_path, umask):
    db = tmp_path / "xdg" / "genu" / "genu.db"
    upgrade_to_head(f"sqlite:///{db}")  # what the API does at start, through db.engine.make_engine
    assert mode(db) == 0o600 and mode(db.parent) == 0o700 and mode(db.parent.parent) == 0o700
    others = [p for p in db.parent.iterdir() if p != db]  # journals SQLite left behind, if any
    assert all(mode(p) == 0o600 for p in others), others


def test_an_existing_database_file_is_made_600(tmp_path, umask):
    db = tmp_path / "genu.db"
    db.touch()
    db.chmod(0o644)
    make_engine(f"sqlite:///{db}").dispose()
    assert mode(db) == 0o600


def test_session_logs_are_600_in_folders_700(tmp_path, umask):
    log_dir = tmp_path / "logs" / "genu1"
    log = SessionLog(log_dir, "s1-1", "genu1", 0.01, 0.0)
    log.append("0,0.0")
    log.close("finished")
    assert mode(log.path) == 0o600 and mode(log_dir) == 0o700 and mode(log_dir.parent) == 0o700
