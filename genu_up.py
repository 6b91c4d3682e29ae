"""``genu up``: the whole product on one machine, as separate processes like a clinic runs them.

The control core (simulated robot, peer on loopback), the clinic service with the dashboard (SQLite by
default) and the 3D view, each its own process; the demo content is created on first run. Ctrl-C (or
SIGTERM) stops them in reverse order: the API first, the core last, so a session in progress is stopped
by its core. If any process dies, the others are stopped and the exit code is 1.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

from backend.config import Settings, default_data_dir

READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class UpConfig:
    settings: Settings
    host: str = "127.0.0.1"
    port: int = 8000
    viewer_port: int = 8080
    robot: str = "genu1"
    zenoh_endpoint: str = "tcp/127.0.0.1:7447"


def _genu(*args: str) -> list[str]:
    return [sys.executable, "-m", "genu_cli", *args]


def _seed(settings: Settings, credentials: Path):
    from backend.demo import seed
    from db.engine import make_engine, make_sessionmaker

    engine = make_engine(settings.database_url)
    try:
        with make_sessionmaker(engine)() as db:
            return seed(db, credentials)
    finally:
        engine.dispose()


def _wait_http(url: str, procs: dict[str, subprocess.Popen], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for name, p in procs.items():
            if p.poll() is not None:
                raise RuntimeError(f"{name} exited with code {p.returncode} while starting")
        try:
            if httpx.get(url, timeout=1.0).status_code < 500:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"{url} did not answer within {timeout_s:.0f} s")


def _stop(procs: dict[str, subprocess.Popen]) -> None:
    for p in reversed(procs.values()):
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for p in reversed(procs.values()):
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def up(cfg: UpConfig) -> int:
    """Run until Ctrl-C or until a process dies; migrations have been applied by the caller."""
    data_dir = default_data_dir()
    account = _seed(cfg.settings, data_dir / "demo-credentials.txt")
    viewer_url = f"http://{cfg.host}:{cfg.viewer_port}"
    env = {
        **os.environ,
        "GENU_DATABASE_URL": cfg.settings.database_url,
        "GENU_ROBOT": cfg.robot,
        "GENU_ZENOH_MODE": "peer",
        "GENU_ZENOH_CONNECT": cfg.zenoh_endpoint,
        "GENU_VIEWER_URL": viewer_url,
    }
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    procs: dict[str, subprocess.Popen] = {}
    # Children ignore the terminal's Ctrl-C (own process group): genu up stops them in order.
    spawn = {"env": env, "start_new_session": True}
    try:
        procs["core"] = subprocess.Popen(
            _genu("core", "--robot", cfg.robot, "--listen", cfg.zenoh_endpoint, "--log-dir", str(data_dir / "logs")),
            **spawn,
        )
        procs["api"] = subprocess.Popen(_genu("api", "--host", cfg.host, "--port", str(cfg.port)), **spawn)
        procs["viewer"] = subprocess.Popen(
            _genu(
                "viewer",
                "--robot",
                cfg.robot,
                "--host",
                cfg.host,
                "--port",
                str(cfg.viewer_port),
                "--connect",
                cfg.zenoh_endpoint,
            ),
            **spawn,
        )
        _wait_http(f"http://{cfg.host}:{cfg.port}/healthz", procs, READY_TIMEOUT_S)
        _wait_http(viewer_url, procs, READY_TIMEOUT_S)
        print(
            f"genu up: dashboard http://{cfg.host}:{cfg.port}/  (3D view {viewer_url})\n"
            f"genu up: log in as {account.name} / {account.password}  (kept in {data_dir / 'demo-credentials.txt'})\n"
            f"genu up: simulated robot {cfg.robot}, database {cfg.settings.database_url}; Ctrl-C stops everything",
            flush=True,
        )
        while not stop.wait(0.5):
            for name, p in procs.items():
                if p.poll() is not None:
                    print(f"genu up: {name} exited with code {p.returncode}; stopping the rest", flush=True)
                    return 1
        return 0
    except RuntimeError as exc:
        print(f"genu up: {exc}; stopping the rest", file=sys.stderr, flush=True)
        return 1
    finally:
        _stop(procs)
        print("genu up: stopped", flush=True)
