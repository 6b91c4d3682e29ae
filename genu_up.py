"""``genu up``: the whole product on one machine, as separate processes like a clinic runs them.

The control core (simulated robot, peer listening on loopback), the clinic service with the dashboard (SQLite
by default) and the 3D view, each its own process; the demo content and the Zenoh credentials
(``<data dir>/zenoh``, controlcore.zenoh_access) are created on first run. The core admits only the clinic's
identities: the API connects as ``backend``, the view as ``viewer``, ``genu estop`` as ``bedside``.

Supervision: an API or view that dies is restarted after a pause that doubles with each quick death (1 s up to
30 s, back to 1 s once it has run a minute), each logged; the core is never stopped because another process
died (a session in progress goes on). The core dying ends genu up (exit 1) after the rest are stopped.
Ctrl-C (or SIGTERM): a session in progress is first stopped along its path (``stop``: the DMP decelerates to
rest), waited for at most EXERCISE_STOP_TIMEOUT_S (then, or on a second Ctrl-C, e-stopped), then the API and
the view are stopped and the core last.
"""

from __future__ import annotations

import json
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
BACKOFF_FIRST_S = 1.0
BACKOFF_MAX_S = 30.0
STABLE_S = 60.0  # a process that ran this long before dying is restarted after BACKOFF_FIRST_S again
# the core's stop ramp and settle time (about 3 s: controlcore's STOP_RAMP_S + STOP_SETTLE_S) with margin
EXERCISE_STOP_TIMEOUT_S = 8.0
MOVING = ("running", "paused", "stopping")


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


def _log(text: str) -> None:
    print(f"genu up: {text}", flush=True)


@dataclass
class _Child:
    """One supervised process and its restart state."""

    name: str
    argv: list[str]
    env: dict[str, str]
    proc: subprocess.Popen | None = None
    started_at: float = 0.0
    quick_deaths: int = 0
    restart_at: float | None = None

    def spawn(self) -> int:
        """Start the process; returns its pid."""
        # its own process group: the terminal's Ctrl-C reaches genu up only, which stops the children in order
        self.proc = subprocess.Popen(self.argv, env=self.env, start_new_session=True)
        self.started_at = time.monotonic()
        self.restart_at = None
        return self.proc.pid

    def died(self) -> int | None:
        """The exit code if the process has ended and no restart is pending yet."""
        if self.proc is None or self.restart_at is not None:
            return None
        return self.proc.poll()

    def schedule_restart(self, now: float) -> float:
        self.quick_deaths = 0 if now - self.started_at >= STABLE_S else self.quick_deaths + 1
        delay = min(BACKOFF_MAX_S, BACKOFF_FIRST_S * 2 ** max(0, self.quick_deaths - 1))
        self.restart_at = now + delay
        return delay


def _stop(children: list[_Child]) -> None:
    procs = [c.proc for c in children if c.proc is not None]
    for p in reversed(procs):
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for p in reversed(procs):
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def stop_exercise(endpoint: str, credentials: Path, robot: str, interrupts: threading.Semaphore) -> None:
    """Stop a session in progress on ``robot``'s core along its path, as the backend identity; e-stop it if it
    is not at rest within EXERCISE_STOP_TIMEOUT_S or on a further interrupt (a release of ``interrupts``).
    Nothing to do when nothing moves or the core does not answer (then nothing of ours can move the robot)."""
    import zenoh

    from controlcore import wire
    from controlcore.zenoh_access import authenticate

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    authenticate(cfg, credentials)
    cmd = wire.keys(robot)["cmd"]

    def ask(verb: str, timeout: float = 2.0) -> dict | None:
        for r in z.get(f"{cmd}/{verb}", timeout=timeout):
            if r.ok is not None:
                try:
                    return wire.decode(r.ok.payload.to_bytes())
                except wire.WireError:
                    return None
        return None

    try:
        z = zenoh.open(cfg)
    except Exception:  # the core is gone
        return
    try:
        status = ask("status")
        if status is None or status.get("state") not in MOVING:
            return
        session = status.get("session")
        _log(f"stopping session {session} along its path (Ctrl-C again: e-stop)")
        ask("stop")
        deadline = time.monotonic() + EXERCISE_STOP_TIMEOUT_S
        while time.monotonic() < deadline:
            if interrupts.acquire(timeout=0.1):
                break
            status = ask("status", timeout=1.0)
            if status is not None and status.get("state") not in MOVING:
                _log(f"session {session} {status.get('state')}")
                return
        reply = ask("estop")
        state = reply.get("state") if reply else "no reply"
        _log(f"session {session} e-stopped ({state})")
    finally:
        z.close()


def _wait_http(url: str, children: list[_Child], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for c in children:
            if c.proc is not None and c.proc.poll() is not None:
                raise RuntimeError(f"{c.name} exited with code {c.proc.returncode} while starting")
        try:
            if httpx.get(url, timeout=1.0).status_code < 500:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"{url} did not answer within {timeout_s:.0f} s")


def up(cfg: UpConfig) -> int:
    """Run until Ctrl-C or until the core dies; migrations have been applied by the caller."""
    from controlcore.zenoh_access import CredentialError, ensure_credentials

    data_dir = default_data_dir()
    try:
        zenoh_dir = ensure_credentials(data_dir / "zenoh")
    except (OSError, CredentialError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) else str(exc)
        print(f"genu up: cannot make the Zenoh credentials in {data_dir / 'zenoh'}: {reason}.", file=sys.stderr)
        return 2
    account = _seed(cfg.settings, data_dir / "demo-credentials.txt")
    viewer_url = f"http://{cfg.host}:{cfg.viewer_port}"
    env = {k: v for k, v in os.environ.items() if k != "GENU_ZENOH_CREDENTIALS"}
    env |= {
        "GENU_DATABASE_URL": cfg.settings.database_url,
        "GENU_ROBOT": cfg.robot,
        "GENU_ZENOH_MODE": "peer",
        "GENU_ZENOH_CONNECT": cfg.zenoh_endpoint,
        "GENU_VIEWER_URL": viewer_url,
    }
    interrupts = threading.Semaphore(0)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: interrupts.release())
    core = _Child(
        "core",
        _genu("core", "--robot", cfg.robot, "--listen", cfg.zenoh_endpoint, "--log-dir", str(data_dir / "logs"))
        + ["--zenoh-users", str(zenoh_dir / "users")],
        env,
    )
    api = _Child(
        "api",
        _genu("api", "--host", cfg.host, "--port", str(cfg.port)),
        env | {"GENU_ZENOH_CREDENTIALS": str(zenoh_dir / "backend")},
    )
    viewer_argv = ["--robot", cfg.robot, "--host", cfg.host, "--port", str(cfg.viewer_port)]
    viewer = _Child(
        "viewer",
        _genu(
            "viewer", *viewer_argv, "--connect", cfg.zenoh_endpoint, "--zenoh-credentials", str(zenoh_dir / "viewer")
        ),
        env,
    )
    children = [core, api, viewer]
    code = 0
    try:
        for c in children:
            _log(f"started {c.name} (pid {c.spawn()})")
        _wait_http(f"http://{cfg.host}:{cfg.port}/healthz", children, READY_TIMEOUT_S)
        _wait_http(viewer_url, children, READY_TIMEOUT_S)
        print(
            f"genu up: dashboard http://{cfg.host}:{cfg.port}/  (3D view {viewer_url})\n"
            f"genu up: log in as {account.name} / {account.password}  (kept in {data_dir / 'demo-credentials.txt'})\n"
            f"genu up: simulated robot {cfg.robot}, database {cfg.settings.database_url}; Zenoh credentials in "
            f"{zenoh_dir} (genu estop uses them); Ctrl-C stops everything",
            flush=True,
        )
        code = _supervise(core, [api, viewer], interrupts)
        if code == 0:
            stop_exercise(cfg.zenoh_endpoint, zenoh_dir / "backend", cfg.robot, interrupts)
    except RuntimeError as exc:
        print(f"genu up: {exc}; stopping the rest", file=sys.stderr, flush=True)
        code = 1
    finally:
        _stop(children)
        print("genu up: stopped", flush=True)
    return code


def _supervise(core: _Child, restartable: list[_Child], interrupts: threading.Semaphore) -> int:
    """Until an interrupt (0) or the core's death (1): restart what dies among ``restartable``."""
    while not interrupts.acquire(timeout=0.2):
        if (rc := core.died()) is not None:
            _log(f"core exited with code {rc}; stopping the rest")
            return 1
        now = time.monotonic()
        for c in restartable:
            if (rc := c.died()) is not None:
                delay = c.schedule_restart(now)
                _log(f"{c.name} exited with code {rc}; restarting it in {delay:g} s (the core goes on)")
            elif c.restart_at is not None and now >= c.restart_at:
                _log(f"restarted {c.name} (pid {c.spawn()})")
    return 0
