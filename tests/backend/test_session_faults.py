"""Faults during a running session, seen from the clinic's record (issue 7 section 2).

- the core SIGKILLed mid-session and restarted: tests/web/test_live_interrupted.py (interrupted within 2 s,
  then every tick the core had flushed stored and the record closed incomplete, with the reason);
- the session log's disk full: the core stops safely, the backend closes the session as ``stopped`` with
  the core's reason and ``record_complete`` false;
- the database down for 30 s mid-session (PostgreSQL behind a TCP proxy the test cuts): the core finishes
  on its own and the backend, once the database is back, stores every tick once and the record is complete.
"""

from __future__ import annotations

import select
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from controlcore.sessionlog import read_log
from tests.backend.conftest import create_account, fresh_database
from tests.backend.test_cli_backend import GENU
from tests.backend.test_sessions import ROBOT, T1, Backend, lab_text
from tests.test_faults import small_tmpfs
from tests.test_service import free_port


class CoreProcess:
    """``genu core`` (simulated robot) as a subprocess, so it can be SIGKILLed and restarted."""

    def __init__(self, log_dir: Path) -> None:
        self.port = free_port()
        self.log_dir = log_dir
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [GENU, "core", "--robot", ROBOT, "--listen", f"tcp/127.0.0.1:{self.port}", "--log-dir", str(self.log_dir)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        assert line.startswith("genu core: robot"), line

    def kill(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.communicate(timeout=10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.communicate()


class Clinic:
    def __init__(
        self, tmp: Path, database_url: str, core: CoreProcess, extra_env: dict[str, str] | None = None
    ) -> None:
        self.core = core
        self.backend = Backend(tmp, database_url, core.port, extra_env)
        try:
            self.backend.start()
            create_account(database_url, "thera", "therapist", "secret-pass-word")
            self.client = self.login()
        except BaseException:
            self.backend.stop()
            raise

    def login(self) -> httpx.Client:
        r = httpx.post(
            f"{self.backend.url}/api/v1/auth/login",
            data={"username": "thera", "password": "secret-pass-word"},
            timeout=10,
        )
        assert r.status_code == 200, r.text
        token = r.json()["access_token"]
        return httpx.Client(
            base_url=f"{self.backend.url}/api/v1", headers={"Authorization": f"Bearer {token}"}, timeout=30.0
        )

    def start_session(self, rows) -> dict:
        c = self.client
        p = c.post("/patients", json={"code": "F-1", "name": "Ana", "date_of_birth": "1961-04-30", "side": "left"})
        assert p.status_code in (201, 409), p.text
        pid = (
            p.json()["id"] if p.status_code == 201 else c.get("/patients", params={"q": "F-1"}).json()["data"][0]["id"]
        )
        prof = c.post("/profiles", data={"name": f"F-{len(rows)}"}, files={"position": ("t.txt", lab_text(rows))})
        assert prof.status_code == 201, prof.text
        from datetime import UTC, datetime, timedelta

        body = {
            "patient_id": pid,
            "profile_id": prof.json()["id"],
            "robot": ROBOT,
            # within the start window (up to 60 min early), after the previous booking's slot
            "start": max(
                datetime.now(UTC) + timedelta(minutes=1), getattr(self, "_free_from", datetime.now(UTC))
            ).isoformat(),
            "params": {"gain_adm": [0.004, 0.002, 0.04, 0.04], "speed_scale": 1.0},
        }
        sched = c.post("/schedules", json=body)
        assert sched.status_code == 201, sched.text
        self._free_from = datetime.fromisoformat(sched.json()["end"]) + timedelta(minutes=5, seconds=1)
        r = c.post("/sessions", json={"schedule_id": sched.json()["id"]})
        assert r.status_code == 201, r.text
        return r.json()

    def wait_ended(self, sid: int, timeout: float) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            try:
                s = self.client.get(f"/sessions/{sid}").json()
                if s.get("outcome") is not None:
                    return s
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, s
            time.sleep(0.2)

    def close(self) -> None:
        self.client.close()
        self.backend.stop()
        self.core.stop()


def running_clinic(tmp: Path, log_dir: Path) -> Iterator[Clinic]:
    core = CoreProcess(log_dir)
    core.start()
    try:
        for url in fresh_database("sqlite", tmp):
            c = Clinic(tmp, url, core)
            try:
                yield c
            finally:
                c.close()
    finally:
        core.stop()  # also when the clinic could not start: no core left running after the test


@pytest.fixture
def clinic_small_disk(tmp_path: Path) -> Iterator[Clinic]:
    with small_tmpfs(tmp_path / "core-logs") as logs:
        yield from running_clinic(tmp_path, logs)


def test_a_full_disk_leaves_a_stopped_record_that_says_why(clinic_small_disk):
    clinic = clinic_small_disk
    s = clinic.start_session(T1)
    done = clinic.wait_ended(s["id"], timeout=40.0)
    assert done["outcome"] == "stopped" and done["record_complete"] is False, done
    assert "No space left on device" in done["fault"] and "without its end line" in done["record_note"]
    log = read_log(clinic.core.log_dir / f"{s['session_key']}.csv")
    assert done["ticks_stored"] == len(log.rows) > 0


class CuttableProxy:
    """A TCP forwarder to PostgreSQL that the test can cut (every connection dropped, new ones refused)."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.port = free_port()
        self._up = threading.Event()
        self._closing = False
        self._conns: list[socket.socket] = []
        self._lock = threading.Lock()
        self._listener: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self.up()

    def up(self) -> None:
        ls = socket.socket()
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        ls.bind(("127.0.0.1", self.port))
        ls.listen(64)
        ls.settimeout(0.2)
        self._listener = ls
        self._up.set()
        self._thread = threading.Thread(target=self._accept, args=(ls,), daemon=True)
        self._thread.start()

    def down(self) -> None:
        self._up.clear()
        assert self._thread is not None and self._listener is not None
        self._thread.join()
        self._listener.close()
        with self._lock:
            for c in self._conns:
                c.close()
            self._conns.clear()

    def _accept(self, ls: socket.socket) -> None:
        while self._up.is_set():
            try:
                client, _ = ls.accept()
            except TimeoutError:
                continue
            server = socket.create_connection(self.target)
            with self._lock:
                self._conns += [client, server]
            threading.Thread(target=self._pump, args=(client, server), daemon=True).start()

    def _pump(self, a: socket.socket, b: socket.socket) -> None:
        try:
            while True:
                ready, _, _ = select.select([a, b], [], [], 0.5)
                for src in ready:
                    data = src.recv(65536)
                    if not data:
                        return
                    (b if src is a else a).sendall(data)
        except (OSError, ValueError):
            return
        finally:
            for s in (a, b):
                try:
                    s.close()
                except OSError:
                    pass

    def close(self) -> None:
        if self._up.is_set():
            self.down()


def test_the_database_down_for_30_s_mid_session_loses_no_tick(tmp_path):
    gen = fresh_database("postgresql", tmp_path)
    url = next(gen)
    proxy = CuttableProxy(("127.0.0.1", 5432))
    core = CoreProcess(tmp_path / "core-logs")
    core.start()
    via_proxy = url.replace("@127.0.0.1:5432/", f"@127.0.0.1:{proxy.port}/")
    clinic: Clinic | None = None
    try:
        clinic = Clinic(tmp_path, via_proxy, core)
        # 32 s: the session ends on the core while the database is still down (from 3 s to 33 s)
        s = clinic.start_session(T1[:3200])
        time.sleep(3.0)
        proxy.down()
        t_down = time.monotonic()
        h = httpx.get(f"{clinic.backend.url}/healthz", timeout=20.0)
        assert h.status_code == 503 and h.json()["db"] == "unreachable"
        time.sleep(max(0.0, 30.0 - (time.monotonic() - t_down)))
        proxy.up()
        done = clinic.wait_ended(s["id"], timeout=60.0)
        assert done["outcome"] == "finished" and done["record_complete"] is True, done
        log = read_log(core.log_dir / f"{s['session_key']}.csv")
        assert log.complete and done["ticks_stored"] == len(log.rows) >= 3190
        page = clinic.client.get(f"/sessions/{s['id']}/ticks", params={"limit": 10_000}).json()
        assert page["rows"] == log.rows  # every tick once, line for line
    finally:
        if clinic is not None:
            clinic.close()
        core.stop()
        proxy.close()
        for _ in gen:
            pass
