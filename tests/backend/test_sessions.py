"""Sessions end to end: a control core (simulated robot) in this process on a loopback Zenoh port, and
``genu api`` in a subprocess (so it can be SIGKILLed) on SQLite and PostgreSQL; both talk only over Zenoh.
The tests of a module run in order on one core: the robot ends each exercise where the next begins."""

from __future__ import annotations

import signal
import statistics
import subprocess
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import numpy as np
import pytest

from controlcore.service import CoreService, ServiceConfig, zenoh_config
from controlcore.sessionlog import read_log
from controlcore.tables import lab_table
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec
from tests.backend.conftest import BACKENDS, create_account, fresh_database
from tests.backend.test_cli_backend import GENU, environ
from tests.test_service import free_port

ROBOT = "clinicbot"
T1 = lab_table("T1")
PARAMS = {"gain_adm": [0.004, 0.002, 0.04, 0.04], "speed_scale": 1.0}
_day = iter(range(1, 10_000))


def lab_text(rows: np.ndarray) -> str:
    return "".join(" ".join(f"{v:.9g}" for v in r) + "\n" for r in rows)


class Backend:
    """``genu api`` as a subprocess on a free port."""

    def __init__(self, tmp: Path, database_url: str, core_port: int, extra_env: dict[str, str] | None = None) -> None:
        self.env = (
            environ(tmp, database_url)
            | {
                "GENU_ZENOH_CONNECT": f"tcp/127.0.0.1:{core_port}",
                "GENU_ROBOT": ROBOT,
            }
            | (extra_env or {})
        )
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [GENU, "api", "--port", str(self.port)],
            env=self.env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 30.0
        while True:
            assert self.proc.poll() is None, "genu api exited"
            try:
                r = httpx.get(f"{self.url}/healthz", timeout=2.0)
                if r.status_code == 200 and r.json()["core"] == "up":
                    return
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "genu api did not start (or does not see the core)"
            time.sleep(0.1)

    def kill(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


class Stack:
    def __init__(self, tmp: Path, database_url: str, extra_env: dict[str, str] | None = None) -> None:
        self.core_port = free_port()
        self.log_dir = tmp / "core-logs"
        self.robot = SimRobot(T1[0], PatientSpec(), seed=1)
        self.core = CoreService(
            self.robot,
            ServiceConfig(robot=ROBOT, log_dir=self.log_dir),
            zenoh_config(listen=[f"tcp/127.0.0.1:{self.core_port}"]),
            advance=self.robot.advance,
            clock=lambda: self.robot.time_s,
        )
        self.core.start()
        self.backend = Backend(tmp, database_url, self.core_port, extra_env)
        try:
            self.backend.start()
            create_account(database_url, "root", "admin", "root-password")
            self.admin = self.client("root", "root-password")
            r = self.admin.post("/users", json={"name": "thera", "role": "therapist", "password": "secret-pass-word"})
            assert r.status_code == 201, r.text
            self.therapist = self.client("thera", "secret-pass-word")
        except BaseException:  # nothing left running when the stack cannot start
            self.backend.stop()
            self.core.close()
            raise

    def client(self, name: str, password: str) -> httpx.Client:
        r = httpx.post(f"{self.backend.url}/api/v1/auth/login", data={"username": name, "password": password})
        assert r.status_code == 200, r.text
        return httpx.Client(
            base_url=f"{self.backend.url}/api/v1",
            headers={"Authorization": f"Bearer {r.json()['access_token']}"},
            timeout=30.0,
        )

    def reconnect(self) -> None:
        """New clients after a backend restart (tokens are in the database: they stay valid)."""
        for c in (self.admin, self.therapist):
            c.close()
        self.admin = self.client("root", "root-password")
        self.therapist = self.client("thera", "secret-pass-word")

    def schedule(self, rows: np.ndarray, robot: str = ROBOT, params: dict | None = None) -> dict:
        t = self.therapist
        r = t.post(
            "/patients",
            json={"code": f"P-{next(_day)}", "name": "Ana", "date_of_birth": "1961-04-30", "side": "left"},
        )
        assert r.status_code == 201, r.text
        patient = r.json()
        r = t.post("/profiles", data={"name": f"T1-{len(rows)}"}, files={"position": ("t1.txt", lab_text(rows))})
        assert r.status_code == 201, r.text
        profile = r.json()
        # within the start window (a session may start up to 60 min early), after the previous booking's slot
        start = max(datetime.now(UTC) + timedelta(minutes=1), getattr(self, "_free_from", datetime.now(UTC)))
        body = {
            "patient_id": patient["id"],
            "profile_id": profile["id"],
            "robot": robot,
            "start": start.isoformat(),
            "params": params or PARAMS,
        }
        r = t.post("/schedules", json=body)
        assert r.status_code == 201, r.text
        self._free_from = datetime.fromisoformat(r.json()["end"]) + timedelta(minutes=5, seconds=1)
        return r.json()

    def wait_session(self, sid: int, pred, timeout: float = 60.0) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            s = self.therapist.get(f"/sessions/{sid}").json()
            if pred(s):
                return s
            assert time.monotonic() < deadline, s
            time.sleep(0.1)

    def close(self) -> None:
        self.admin.close()
        self.therapist.close()
        self.backend.stop()
        self.core.close()


@pytest.fixture(scope="module", params=BACKENDS)
def stack(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    tmp = tmp_path_factory.mktemp("stack")
    for url in fresh_database(request.param, tmp):
        s = Stack(tmp, url)
        try:
            yield s
        finally:
            s.close()


def test_a_backend_killed_mid_session_catches_up_and_stores_every_tick_once(stack):
    sched = stack.schedule(T1[0:600])
    r = stack.therapist.post("/sessions", json={"schedule_id": sched["id"]})
    assert r.status_code == 201, r.text
    s = r.json()
    assert s["state"] == "running" and s["session_key"] == f"s{s['id']}-{sched['id']}" and s["outcome"] is None
    time.sleep(2.0)
    before = stack.therapist.get(f"/sessions/{s['id']}").json()
    assert before["outcome"] is None and before["ticks_stored"] > 0, before  # ingestion was under way
    stack.backend.kill()
    time.sleep(0.5)
    stack.backend.start()
    stack.reconnect()
    done = stack.wait_session(s["id"], lambda x: x["outcome"] is not None)
    assert done["outcome"] == "finished" and done["state"] == "finished" and done["ended_at"] is not None

    core_log = read_log(stack.log_dir / f"{s['session_key']}.csv")
    assert core_log.complete
    n = len(core_log.rows)
    assert n > 500 and done["ticks_stored"] == n
    page = stack.therapist.get(f"/sessions/{s['id']}/ticks", params={"from": 0, "limit": 10_000}).json()
    assert page["columns"] == core_log.columns
    assert [int(row[0]) for row in page["rows"]] == list(range(n))  # seq 0..n-1, each once
    assert page["rows"] == core_log.rows  # line for line
    tail = stack.therapist.get(f"/sessions/{s['id']}/ticks", params={"from": n - 5, "limit": 3}).json()
    assert tail["rows"] == core_log.rows[n - 5 : n - 2]
    listed = stack.admin.get("/sessions", params={"schedule_id": sched["id"]}).json()
    assert listed["count"] == 1 and listed["data"][0]["id"] == s["id"]


def _timed(client: httpx.Client, path: str) -> tuple[httpx.Response, float]:
    t0 = time.perf_counter()
    r = client.post(path)
    return r, time.perf_counter() - t0


def test_pause_resume_estop_are_forwarded_within_100_ms_and_refusals_are_409(stack):
    sched = stack.schedule(T1[599:1400])
    r = stack.therapist.post("/sessions", json={"schedule_id": sched["id"]})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    times = {}
    try:
        # the robot stands where the last test's session ended, near this profile's first pose: an approach
        # of a few mm first (paused, it resumes approaching)
        deadline = time.monotonic() + 10.0
        while stack.core.state != "running" and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        for k, (verb, state) in enumerate((("pause", "paused"), ("resume", "running")) * 2):
            r, times[f"{verb} {k}"] = _timed(stack.therapist, f"/sessions/{sid}/{verb}")
            assert r.status_code == 200, r.text
            assert r.json()["reply"]["ok"] and r.json()["session"]["state"] == state
        r, _ = _timed(stack.therapist, f"/sessions/{sid}/resume")  # running: the core refuses
        assert r.status_code == 409 and "cannot resume while running" in r.json()["detail"], r.text
        other = stack.schedule(T1[599:700])
        r = stack.therapist.post("/sessions", json={"schedule_id": other["id"]})  # one exercise at a time
        assert r.status_code == 409 and "cannot load while running" in r.json()["detail"], r.text
        assert stack.therapist.get("/sessions", params={"schedule_id": other["id"]}).json()["count"] == 0
        r, times["estop"] = _timed(stack.therapist, f"/sessions/{sid}/estop")
        assert r.status_code == 200 and r.json()["reply"]["state"] == "stopped", r.text
    finally:
        stack.therapist.post(f"/sessions/{sid}/estop")  # a failure above must not leave the core busy
    print({k: round(v * 1e3, 1) for k, v in times.items()}, "ms")
    # the median is the requirement's figure; one answer may be late when the machine is shared (130 ms seen
    # at load 8), not twice as late
    assert statistics.median(times.values()) < 0.100 and max(times.values()) < 0.200, times
    done = stack.wait_session(sid, lambda x: x["outcome"] is not None)
    assert done["outcome"] == "stopped"
    assert done["ticks_stored"] == len(read_log(stack.log_dir / f"{done['session_key']}.csv").rows)
    viewer_denied = stack.admin.post(f"/sessions/{sid}/pause")
    assert viewer_denied.status_code == 403


def test_speed_scale_plays_the_profile_resampled_in_time(stack):
    sched = stack.schedule(T1[0:101], params={"gain_adm": [0.01] * 4, "speed_scale": 0.5})
    assert sched["duration_s"] == pytest.approx(2.0)  # 100 steps at half speed: 200 steps of 0.01 s
    r = stack.therapist.post("/sessions", json={"schedule_id": sched["id"]})
    assert r.status_code == 201, r.text
    done = stack.wait_session(r.json()["id"], lambda x: x["outcome"] is not None)
    rows = stack.therapist.get(f"/sessions/{done['id']}/ticks", params={"from": 0, "limit": 10_000}).json()["rows"]
    exercise = [row for row in rows if row[2] != "approaching"]  # after the approach from the last test's end
    assert done["outcome"] == "finished" and done["ticks_stored"] == len(rows), done
    assert len(exercise) == 200 and rows[-1][2] == "finished"  # one tick per 0.01 s step


def test_a_robot_without_a_core_is_503_naming_it(stack):
    sched = stack.schedule(T1[0:101], robot="ghostbot")
    t0 = time.perf_counter()
    r = stack.therapist.post("/sessions", json={"schedule_id": sched["id"]})
    assert r.status_code == 503 and "ghostbot" in r.json()["detail"], r.text
    assert time.perf_counter() - t0 < 10.0
    assert stack.therapist.get("/sessions", params={"schedule_id": sched["id"]}).json()["count"] == 0
    assert stack.therapist.get("/sessions/999999").status_code == 404


def test_healthz_sees_the_core(stack):
    assert httpx.get(f"{stack.backend.url}/healthz").json() == {"status": "ok", "db": "ok", "core": "up"}
