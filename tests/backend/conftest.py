"""Fixtures for db/ and backend/: a fresh database per run, on SQLite and on the machine's PostgreSQL.

PostgreSQL: ``GENU_TEST_PG_ADMIN_URL`` (default ``postgresql://postgres@127.0.0.1:5432/test``) is used to
CREATE a database ``genu_test_<uuid>`` and to DROP it WITH (FORCE) at the end. If that server is not
reachable the PostgreSQL cases are skipped (or fail under ``CI``).
"""

from __future__ import annotations

import itertools
import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

PG_ADMIN_URL = os.environ.get("GENU_TEST_PG_ADMIN_URL", "postgresql://postgres@127.0.0.1:5432/test")
BACKENDS = ("sqlite", "postgresql")


def _pg_database() -> Iterator[str]:
    import psycopg

    name = f"genu_test_{uuid.uuid4().hex}"
    try:
        admin = psycopg.connect(PG_ADMIN_URL, autocommit=True, connect_timeout=5)
    except psycopg.OperationalError as exc:
        if os.environ.get("CI"):
            pytest.fail(f"PostgreSQL not reachable at {PG_ADMIN_URL}: {exc}")
        pytest.skip(f"PostgreSQL not reachable at {PG_ADMIN_URL}")
    with admin:
        admin.execute(f'CREATE DATABASE "{name}"')
        base = PG_ADMIN_URL.rsplit("/", 1)[0].replace("postgresql://", "postgresql+psycopg://", 1)
        try:
            yield f"{base}/{name}"
        finally:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def fresh_database(kind: str, tmp: Path) -> Iterator[str]:
    """Yield the URL of an empty database of ``kind`` (sqlite or postgresql), removed afterwards."""
    if kind == "sqlite":
        yield f"sqlite:///{tmp / 'genu.db'}"
    else:
        yield from _pg_database()


@pytest.fixture(params=BACKENDS)
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """An empty database, fresh for each test."""
    yield from fresh_database(request.param, tmp_path)


class LiveServer:
    """``create_app`` under a real uvicorn in a thread, on 127.0.0.1 and a port the OS chose."""

    def __init__(self, database_url: str) -> None:
        import socket
        import threading

        import uvicorn

        from backend.config import Settings
        from backend.main import create_app

        self.database_url = database_url
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.bind(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self._sock.getsockname()[1]}"
        config = uvicorn.Config(
            create_app(Settings(database_url=database_url)), log_level="warning", ws="none", lifespan="on"
        )
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [self._sock]}, daemon=True)

    def __enter__(self) -> LiveServer:
        import time

        self._thread.start()
        deadline = time.monotonic() + 20.0
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the API server did not start")
            time.sleep(0.01)
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=10.0)
        self._sock.close()


def create_account(database_url: str, name: str, role: str, password: str) -> None:
    """An account made directly in the database, as ``genu admin create-user`` does."""
    from backend.crud.users import create_user
    from db.engine import make_engine, make_sessionmaker

    engine = make_engine(database_url)
    try:
        with make_sessionmaker(engine)() as session:
            create_user(session, None, name, role, password)
    finally:
        engine.dispose()


@pytest.fixture(scope="module", params=BACKENDS)
def server(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """A running API on a fresh database (one per module and backend), with an admin ``root``."""
    for url in fresh_database(request.param, tmp_path_factory.mktemp("db")):
        with LiveServer(url) as live:
            create_account(url, "root", "admin", "root-password")
            yield live


# ---- API clients and accounts, shared by the API test modules (module scope: one set per server)

_ids = itertools.count(1)


def unique(prefix: str) -> str:
    return f"{prefix}{next(_ids)}"


def login(server, name: str, password: str) -> httpx.Response:
    return httpx.post(f"{server.url}/api/v1/auth/login", data={"username": name, "password": password})


def client_for(server, name: str, password: str) -> httpx.Client:
    r = login(server, name, password)
    assert r.status_code == 200, r.text
    token = r.json()["access_token"]
    return httpx.Client(base_url=f"{server.url}/api/v1", headers={"Authorization": f"Bearer {token}"})


@pytest.fixture(scope="module")
def admin(server) -> Iterator[httpx.Client]:
    with client_for(server, "root", "root-password") as c:
        yield c


def _account(server, admin: httpx.Client, role: str) -> Iterator[httpx.Client]:
    name = unique(role)
    r = admin.post("/users", json={"name": name, "role": role, "password": "secret-pass-word"})
    assert r.status_code == 201, r.text
    with client_for(server, name, "secret-pass-word") as c:
        yield c


@pytest.fixture(scope="module")
def therapist(server, admin) -> Iterator[httpx.Client]:
    yield from _account(server, admin, "therapist")


@pytest.fixture(scope="module")
def viewer(server, admin) -> Iterator[httpx.Client]:
    yield from _account(server, admin, "viewer")


def new_patient(therapist: httpx.Client, **over) -> dict:
    body = {"code": unique("P-"), "name": "Ana Souza", "date_of_birth": "1961-04-30", "side": "left"} | over
    r = therapist.post("/patients", json=body)
    assert r.status_code == 201, r.text
    return r.json()


@pytest.fixture(scope="module")
def server_db(server) -> Iterator:
    """A SQLAlchemy sessionmaker on the running server's database, for rows the API cannot make (a
    session's stored ticks without a core)."""
    from db.engine import make_engine, make_sessionmaker

    engine = make_engine(server.database_url)
    try:
        yield make_sessionmaker(engine)
    finally:
        engine.dispose()
