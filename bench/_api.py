"""``genu api`` for the benchmarks: a subprocess on a free loopback port with a therapist ``bench``.

A sibling module of the benchmark scripts (``from _api import ...``: a script's folder is on sys.path).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx

PASSWORD = "bench-password"
START_TIMEOUT_S = 60.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def running_api(
    database_url: str, data_dir: str | None = None, core: tuple[str, str] | None = None
) -> Iterator[tuple[str, int]]:
    """Migrate ``database_url`` (by creating the account), start ``genu api`` on it and yield its base URL and
    pid; ``core`` is (the robot, its core's Zenoh endpoint), else no core is reachable (the endpoint is a free
    port)."""
    genu = str(Path(sys.executable).with_name("genu"))
    env = {k: v for k, v in os.environ.items() if not k.startswith("GENU_")} | {
        "GENU_DATABASE_URL": database_url,
        "GENU_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}" if core is None else core[1],
    }
    if core is not None:
        env["GENU_ROBOT"] = core[0]
    if data_dir is not None:
        env["XDG_DATA_HOME"] = data_dir
    subprocess.run(
        [genu, "admin", "create-user", "bench", "--role", "therapist", "--password-stdin"],
        input=f"{PASSWORD}\n", text=True, env=env, check=True, capture_output=True,
    )  # fmt: skip
    port = free_port()
    server = subprocess.Popen(
        [genu, "api", "--host", "127.0.0.1", "--port", str(port)],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            try:
                if httpx.get(f"{base}/healthz", timeout=2.0).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline or server.poll() is not None:
                raise SystemExit("genu api did not start")
            time.sleep(0.05)
        yield base, server.pid
    finally:
        server.terminate()
        server.wait(timeout=15)


def token(base: str) -> str:
    """A fresh bearer token of the therapist ``bench`` on ``base``."""
    r = httpx.post(f"{base}/api/v1/auth/login", data={"username": "bench", "password": PASSWORD}, timeout=30.0)
    r.raise_for_status()
    return r.json()["access_token"]


def login(base: str, timeout_s: float = 30.0) -> httpx.Client:
    """An API client for ``base`` logged in as the therapist ``bench``."""
    headers = {"Authorization": f"Bearer {token(base)}"}
    return httpx.Client(base_url=f"{base}/api/v1", headers=headers, timeout=timeout_s)
