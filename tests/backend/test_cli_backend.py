"""``genu admin create-user`` and ``genu api`` as real processes."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

GENU = shutil.which("genu", path=str(Path(sys.executable).parent)) or "genu"


def genu(*args: str, env: dict[str, str], stdin: str = "", timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [GENU, *args], input=stdin, capture_output=True, text=True, timeout=timeout, check=False, env=env
    )


def environ(tmp_path: Path, database_url: str | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GENU_")}
    env["XDG_DATA_HOME"] = str(tmp_path / "xdg")
    if database_url is not None:
        env["GENU_DATABASE_URL"] = database_url
    return env


def assert_usage_error(res: subprocess.CompletedProcess[str], *fragments: str) -> None:
    assert res.returncode == 2, res
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    for f in fragments:
        assert f in lines[0], lines[0]


def test_create_user_then_duplicate_and_bad_input(tmp_path, database_url):
    env = environ(tmp_path, database_url)
    ok = genu("admin", "create-user", "ana", "--role", "admin", "--password-stdin", env=env, stdin="pass-word-0001\n")
    assert ok.returncode == 0, ok.stderr
    assert "created admin 'ana'" in ok.stdout
    dup = genu("admin", "create-user", "ana", "--role", "viewer", "--password-stdin", env=env, stdin="pass-word-0002\n")
    assert_usage_error(dup, "a user named 'ana' already exists")
    role = genu("admin", "create-user", "bob", "--role", "root", "--password-stdin", env=env, stdin="pass-word-0002\n")
    assert_usage_error(role, "--role must be one of admin, therapist, viewer")
    empty = genu("admin", "create-user", "bob", "--role", "viewer", "--password-stdin", env=env, stdin="\n")
    assert_usage_error(empty, "the password must not be empty")
    short = genu("admin", "create-user", "bob", "--role", "viewer", "--password-stdin", env=env, stdin="abc\n")
    assert_usage_error(short, "the password must have at least 12 characters")
    for weak, rule in (
        ("12345678\n", "must have at least 12 characters"),
        (" " * 12 + "\n", "must mix two kinds of character"),
        ("\x00" * 8 + "\n", "must not contain control characters"),
        ("Password1234!\n", "is too common"),
    ):
        res = genu("admin", "create-user", "bob", "--role", "viewer", "--password-stdin", env=env, stdin=weak)
        assert_usage_error(res, f"the password {rule}")
    name = genu(
        "admin", "create-user", "b b", "--role", "viewer", "--password-stdin", env=env, stdin="pass-word-0002\n"
    )
    assert_usage_error(name, "NAME must be")


def test_default_database_is_sqlite_in_the_data_directory(tmp_path):
    env = environ(tmp_path, None)
    res = genu("admin", "create-user", "ana", "--role", "admin", "--password-stdin", env=env, stdin="pass-word-0001\n")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "xdg" / "genu" / "genu.db").is_file()


def test_bad_database_url_and_port_are_usage_errors(tmp_path):
    env = environ(tmp_path, "mysql://x@localhost/db")
    res = genu("admin", "create-user", "ana", "--role", "admin", "--password-stdin", env=env, stdin="pass-word-0001\n")
    assert_usage_error(res, "GENU_DATABASE_URL: must start with sqlite://")
    env = environ(tmp_path, "postgresql://nobody:secret@127.0.0.1:1/none")
    res = genu("admin", "create-user", "ana", "--role", "admin", "--password-stdin", env=env, stdin="pass-word-0001\n")
    assert_usage_error(res, "cannot open the database")
    assert "secret" not in res.stderr
    assert_usage_error(genu("api", "--port", "0", env=environ(tmp_path, None)), "--port must be between 1 and 65535")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_api_serves_and_the_cli_account_logs_in(tmp_path):
    env = environ(tmp_path, f"sqlite:///{tmp_path / 'clinic.db'}")
    res = genu("admin", "create-user", "ana", "--role", "admin", "--password-stdin", env=env, stdin="pass-word-0001\n")
    assert res.returncode == 0, res.stderr
    port = _free_port()
    proc = subprocess.Popen(
        [GENU, "api", "--port", str(port)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 30.0
        while True:
            assert proc.poll() is None, proc.communicate()
            try:
                if httpx.get(f"{base}/healthz", timeout=1.0).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "genu api did not start"
            time.sleep(0.05)
        r = httpx.post(f"{base}/api/v1/auth/login", data={"username": "ana", "password": "pass-word-0001"})
        assert r.status_code == 200
        me = httpx.get(f"{base}/api/v1/auth/me", headers={"Authorization": f"Bearer {r.json()['access_token']}"})
        assert me.json()["role"] == "admin"
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=15)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert f"http://127.0.0.1:{port}" in out


@pytest.mark.parametrize("argv", [["admin"], ["admin", "create-user", "ana"]])
def test_missing_arguments_are_usage_errors(tmp_path, argv):
    assert_usage_error(genu(*argv, env=environ(tmp_path, None)))


def test_api_on_a_taken_port_is_a_usage_error(tmp_path):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        res = subprocess.run(
            [GENU, "api", "--port", str(port)],
            env=environ(tmp_path, f"sqlite:///{tmp_path / 'g.db'}"),
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert_usage_error(res, f"127.0.0.1:{port}", "in use")
    assert not (tmp_path / "g.db").exists()  # refused before touching the database
