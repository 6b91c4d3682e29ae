"""The deployment's topology without Docker: a Zenoh router, two control cores and the API, each its own process,
on loopback addresses of their own (router 127.0.0.2, API 127.0.0.4; the cores only connect out), every Zenoh
session a client of the router, as in docker-compose.yml. Checked: two robots' sessions at once without
cross-talk, and a router SIGKILLed and restarted mid-session without a tick lost."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import numpy as np
import pytest
import zenoh

from controlcore.service import zenoh_config
from controlcore.sessionlog import read_log
from controlcore.tables import lab_table
from tests.backend.test_cli_backend import environ
from tests.test_cli import GENU

ROUTER_HOST = "127.0.0.2"
API_HOST = "127.0.0.4"
ROBOTS = ("genuA", "genuB")
T1 = lab_table("T1")
PARAMS = {"gain_adm": [0.004, 0.002, 0.04, 0.04], "speed_scale": 1.0}
START_S = 60.0  # at most, for a process's start (imports, migrations, the first Zenoh session) on a busy machine


def free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def lab_text(rows: np.ndarray) -> str:
    return "".join(" ".join(f"{v:.9g}" for v in r) + "\n" for r in rows)


def wait_until(what: str, probe: Callable[[], object], timeout: float, every: float = 0.1) -> object:
    """Poll ``probe`` until it returns something truthy; fail naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        result = probe()
        if result:
            return result
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
        time.sleep(every)


class Proc:
    """A child process whose output goes to a file: no pipe to fill up or to leave open."""

    def __init__(self, name: str, argv: list[str], log: Path, env: dict[str, str] | None = None) -> None:
        self.name, self.argv, self.log, self.env = name, argv, log, env
        self.p: subprocess.Popen | None = None
        self._skip = 0  # bytes of output from earlier starts (a restart appends to the same file)

    def start(self) -> Proc:
        self._skip = self.log.stat().st_size if self.log.exists() else 0
        with self.log.open("ab") as out:
            self.p = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=out, env=self.env)
        return self

    def output(self) -> str:
        """What this start has printed so far."""
        with self.log.open("rb") as f:
            f.seek(self._skip)
            return f.read().decode("utf-8", errors="replace")

    def wait_for(self, text: str, timeout: float = START_S) -> None:
        def seen() -> bool:
            assert self.p is not None and self.p.poll() is None, f"{self.name} exited:\n{self.output()[-2000:]}"
            return text in self.output()

        wait_until(f"{self.name} to print {text!r}", seen, timeout, every=0.02)

    def kill(self) -> None:
        assert self.p is not None
        self.p.send_signal(signal.SIGKILL)
        self.p.wait(timeout=10)

    def stop(self) -> None:
        """SIGTERM (every genu process brakes or shuts down cleanly on it), SIGKILL if it lingers."""
        if self.p is None or self.p.poll() is not None:
            return
        self.p.send_signal(signal.SIGTERM)
        try:
            self.p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait(timeout=10)


class StateWatch:
    """A subscriber on ``genu/<robot>/state``: which robots and sessions its payloads name, and when."""

    def __init__(self, z: zenoh.Session, robot: str) -> None:
        self.robots: set[str] = set()
        self.sessions: set[str | None] = set()
        self.last_at = 0.0
        self._lock = threading.Lock()
        self._sub = z.declare_subscriber(f"genu/{robot}/state", self._on_sample)  # held: dropping it undeclares

    def _on_sample(self, sample: zenoh.Sample) -> None:
        msg = json.loads(sample.payload.to_bytes())
        with self._lock:
            self.robots.add(msg["robot"])
            self.sessions.add(msg["session"])
            self.last_at = time.monotonic()

    def seen(self) -> tuple[set[str], set[str | None], float]:
        with self._lock:
            return set(self.robots), set(self.sessions), self.last_at


class Topology:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.endpoint = f"tcp/{ROUTER_HOST}:{free_port(ROUTER_HOST)}"
        self.api_url = f"http://{API_HOST}:{free_port(API_HOST)}"
        self.env = environ(tmp, f"sqlite:///{tmp / 'genu.db'}") | {
            "GENU_ZENOH_MODE": "client",
            "GENU_ZENOH_CONNECT": self.endpoint,
            "GENU_ROBOT": ROBOTS[0],
            "GENU_ROBOTS": ",".join(ROBOTS),
        }
        self.router = self._router()
        self.cores = {
            r: Proc(
                r,
                [GENU, "core", "--robot", r, "--mode", "client", "--connect", self.endpoint, "--log-dir", str(tmp / r)],
                tmp / f"{r}.out",
            )
            for r in ROBOTS
        }
        host, port = self.api_url.removeprefix("http://").split(":")
        self.api = Proc("api", [GENU, "api", "--host", host, "--port", port], tmp / "api.out", self.env)
        self.z: zenoh.Session | None = None
        self.watch: dict[str, StateWatch] = {}
        self.clients: list[httpx.Client] = []
        self._day = iter(range(1, 10_000))
        self._free_from = datetime.now(UTC)

    def _router(self) -> Proc:
        return Proc("router", [GENU, "router", "--listen", self.endpoint], self.tmp / "router.out")

    def start(self) -> None:
        self.router.start().wait_for("genu router: listening")
        for core in self.cores.values():
            core.start()
        for name, role in (("root", "admin"), ("thera", "therapist")):
            res = subprocess.run(
                [GENU, "admin", "create-user", name, "--role", role, "--password-stdin"],
                input=f"{name}-password\n",
                env=self.env,
                capture_output=True,
                text=True,
                timeout=START_S,
                check=False,
            )
            assert res.returncode == 0, res.stderr
        self.api.start()
        for core in self.cores.values():
            core.wait_for("genu core: robot")
        self.z = zenoh.open(zenoh_config(mode="client", connect=[self.endpoint]))
        self.watch = {r: StateWatch(self.z, r) for r in ROBOTS}
        for r in ROBOTS:
            wait_until(f"{r}'s core to answer status through the router", lambda r=r: self.core_status(r), START_S)
        wait_until("the API to see genuA's core", self.api_sees_core, START_S)
        self.therapist = self.client("thera", "thera-password")

    def close(self) -> None:
        for c in self.clients:
            c.close()
        if self.z is not None:
            self.z.close()
        for proc in (self.api, *self.cores.values(), self.router):
            proc.stop()

    def restart_router(self) -> None:
        self.router = self._router()
        self.router.start().wait_for("genu router: listening")

    def core_status(self, robot: str) -> dict | None:
        assert self.z is not None
        for reply in self.z.get(f"genu/{robot}/cmd/status", timeout=1.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        return None

    def api_sees_core(self) -> bool:
        try:
            r = httpx.get(f"{self.api_url}/healthz", timeout=2.0, trust_env=False)
        except httpx.TransportError:
            assert self.api.p is not None and self.api.p.poll() is None, self.api.output()[-2000:]
            return False
        return r.status_code == 200 and r.json()["core"] == "up"

    def api_robot(self, robot: str, what: str) -> dict | None:
        """The API's view of a robot (``status``: its core's reply; ``state``: its latest state message)."""
        r = self.therapist.get(f"/robots/{robot}/{what}")
        return r.json() if r.status_code == 200 else None

    def client(self, name: str, password: str) -> httpx.Client:
        # trust_env off: a proxy from the environment must not see 127.0.0.4 as a remote host
        r = httpx.post(
            f"{self.api_url}/api/v1/auth/login", data={"username": name, "password": password}, trust_env=False
        )
        assert r.status_code == 200, r.text
        c = httpx.Client(
            base_url=f"{self.api_url}/api/v1",
            headers={"Authorization": f"Bearer {r.json()['access_token']}"},
            timeout=30.0,
            trust_env=False,
        )
        self.clients.append(c)
        return c

    def schedule(self, rows: np.ndarray, robot: str) -> dict:
        t = self.therapist
        day = next(self._day)
        r = t.post("/patients", json={"code": f"P-{day}", "name": "Ana", "date_of_birth": "1961-04-30", "side": "left"})
        assert r.status_code == 201, r.text
        patient = r.json()
        r = t.post("/profiles", data={"name": f"T1-{len(rows)}"}, files={"position": ("t1.txt", lab_text(rows))})
        assert r.status_code == 201, r.text
        body = {
            "patient_id": patient["id"],
            "profile_id": r.json()["id"],
            "robot": robot,
            # within the start window (up to 60 min early), after the previous booking's slot
            "start": max(datetime.now(UTC) + timedelta(minutes=1), self._free_from).isoformat(),
            "params": PARAMS,
        }
        r = t.post("/schedules", json=body)
        assert r.status_code == 201, r.text
        self._free_from = datetime.fromisoformat(r.json()["end"]) + timedelta(minutes=5, seconds=1)
        return r.json()

    def start_session(self, rows: np.ndarray, robot: str) -> dict:
        r = self.therapist.post("/sessions", json={"schedule_id": self.schedule(rows, robot)["id"]})
        assert r.status_code == 201, r.text
        return r.json()

    def session(self, sid: int) -> dict:
        return self.therapist.get(f"/sessions/{sid}").json()

    def wait_ended(self, sid: int, timeout: float = 30.0) -> dict:
        return wait_until(f"session {sid} to end", lambda: (s := self.session(sid))["outcome"] and s, timeout)

    def assert_fully_ingested(self, session: dict, robot: str) -> list[list[str]]:
        """The API stored exactly the core's log of this session, from this robot's log folder only."""
        key = session["session_key"]
        path = self.tmp / robot / f"{key}.csv"
        log = read_log(path)
        assert log.complete and log.meta["session"] == key and log.meta["robot"] == robot
        end = path.read_text(encoding="utf-8").splitlines()[-1]
        n = len(log.rows)
        assert end == f"# end ticks={n} state={session['outcome']}"  # the core's own count
        assert session["ticks_stored"] == n
        page = self.therapist.get(f"/sessions/{session['id']}/ticks", params={"from": 0, "limit": 10_000}).json()
        assert [int(row[0]) for row in page["rows"]] == list(range(n))  # seq contiguous from 0, each once
        assert page["rows"] == log.rows  # line for line: nothing from another session or robot
        for other in ROBOTS:
            if other != robot:
                assert not any(key in p.read_text(encoding="utf-8") for p in (self.tmp / other).glob("*.csv"))
        return log.rows


@pytest.fixture(scope="module")
def topo(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Topology]:
    t = Topology(tmp_path_factory.mktemp("topology"))
    try:
        t.start()
        yield t
    finally:
        t.close()


def test_two_robots_run_sessions_at_once_through_the_router_without_cross_talk(topo):
    rows = T1[:300]
    started = {r: topo.start_session(rows, r) for r in ROBOTS}
    for robot, s in started.items():
        assert s["state"] == "running" and s["robot"] == robot, s
    for robot, s in started.items():
        done = topo.wait_ended(s["id"])
        assert done["outcome"] == "finished", done
        logged = topo.assert_fully_ingested(done, robot)
        # one line per DMP step: the exercise ends when the phase reaches the last row, rows - 1 steps in
        assert len([r for r in logged if r[2] != "approaching"]) == len(rows) - 1
    for robot in ROBOTS:
        robots, sessions, _ = topo.watch[robot].seen()
        assert robots == {robot}
        assert started[robot]["session_key"] in sessions
        assert sessions <= {None, started[robot]["session_key"]}
        assert topo.api_robot(robot, "state")["robot"] == robot  # the API's own subscriptions, too
        assert topo.api_robot(robot, "status")["session"] == started[robot]["session_key"]


def test_a_router_killed_and_restarted_mid_session_loses_no_tick(topo):
    rows = T1[:600]
    s = topo.start_session(rows, "genuA")
    wait_until("ingestion to be under way", lambda: topo.session(s["id"])["ticks_stored"] > 0, 10.0)
    topo.router.kill()
    killed_at = time.monotonic()
    # mid-session (600 rows are 6 s of exercise): the API has lost the core's token with the router, and says so
    lost = wait_until("the session interrupted", lambda: (x := topo.session(s["id"]))["outcome"] and x, 2.0)
    assert lost["outcome"] == "interrupted" and lost["record_complete"] is None, lost
    time.sleep(max(0.0, 1.0 - (time.monotonic() - killed_at)))
    topo.restart_router()  # on the same endpoint, launched 1 s after the kill
    done = wait_until("the record", lambda: (x := topo.session(s["id"]))["record_complete"] is not None and x, 30.0)
    assert done["outcome"] == "finished", done  # the core ran on alone; the API caught up once reconnected
    logged = topo.assert_fully_ingested(done, "genuA")
    # rows - 1 DMP steps, after the approach from where the last test's session left the robot
    assert len([r for r in logged if r[2] != "approaching"]) == len(rows) - 1
    assert topo.api_sees_core()
    for robot in ROBOTS:
        wait_until(f"{robot}'s core through the new router", lambda r=robot: topo.core_status(r), 10.0)
        wait_until(f"{robot}'s state stream again", lambda r=robot: topo.watch[r].seen()[2] > killed_at + 1.0, 10.0)
        wait_until(f"the API to reach {robot} again", lambda r=robot: topo.api_robot(r, "status"), 10.0)
        state = wait_until(f"the API's {robot} state again", lambda r=robot: topo.api_robot(r, "state"), 10.0)
        assert state["robot"] == robot
    # and the API reaches the other robot again: a whole session on genuB after the restart
    b = topo.start_session(T1[:200], "genuB")
    done_b = topo.wait_ended(b["id"])
    assert done_b["outcome"] == "finished", done_b
    topo.assert_fully_ingested(done_b, "genuB")


def test_an_api_started_before_the_router_connects_once_it_is_up(tmp_path):
    """Start order must not matter: the API keeps retrying its Zenoh session (every 2 s) and serves the
    database meanwhile; once the router and a core are up, it reaches the core."""
    t = Topology(tmp_path)
    try:
        subprocess.run(
            [GENU, "admin", "create-user", "thera", "--role", "therapist", "--password-stdin"],
            input="thera-password\n",
            env=t.env,
            capture_output=True,
            text=True,
            timeout=START_S,
            check=True,
        )
        t.api.start()
        wait_until("the API to answer", lambda: _healthz(t), START_S)
        assert _healthz(t)["core"] == "down" and _healthz(t)["db"] == "ok"
        t.router.start().wait_for("genu router: listening")
        t.cores["genuA"].start().wait_for("genu core: robot")
        wait_until("the API to see genuA's core", t.api_sees_core, 20.0)
    finally:
        t.close()


def _healthz(t: Topology) -> dict | None:
    try:
        return httpx.get(f"{t.api_url}/healthz", timeout=2.0, trust_env=False).json()
    except httpx.TransportError:
        return None
