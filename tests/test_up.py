"""``genu up`` as a user runs it: every process starts, the demo content exists on first run (and only
once), the printed URL and credentials work, the 3D view answers, and Ctrl-C stops everything; an API and a
view SIGKILLed mid-session are restarted while the core runs on, and Ctrl-C stops the session along its path."""

from __future__ import annotations

import json
import os
import re
import signal
import stat
import subprocess
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import pytest
import zenoh
from sqlalchemy import text

from controlcore.service import zenoh_config
from controlcore.sessionlog import read_log
from controlcore.tables import lab_table
from db.engine import make_engine
from tests.backend.test_cli_backend import GENU, environ
from tests.test_service import free_port

READY = re.compile(r"genu up: log in as (\S+) / (\S+)")


def run_up(tmp: Path, ports: tuple[int, int, int]) -> tuple[subprocess.Popen, str, str, list[str]]:
    api, viewer, zport = ports
    proc = subprocess.Popen(
        [GENU, "up", "--port", str(api), "--viewer-port", str(viewer), "--zenoh", f"tcp/127.0.0.1:{zport}"],
        env=environ(tmp, None),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    deadline = time.monotonic() + 90.0
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line.rstrip())
        m = READY.search(line)
        if m:
            return proc, m.group(1), m.group(2), lines
    proc.kill()
    proc.communicate()
    pytest.fail("genu up did not get ready:\n" + "\n".join(lines))


def stop(proc: subprocess.Popen, lines: list[str]) -> int:
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    lines.extend(out.splitlines())
    return proc.returncode


def test_genu_up_starts_everything_seeds_the_demo_once_and_stops_on_ctrl_c(tmp_path):
    ports = (free_port(), free_port(), free_port())
    api = f"http://127.0.0.1:{ports[0]}"
    proc, name, password, lines = run_up(tmp_path, ports)
    clients: list[httpx.Client] = []
    try:
        assert any(f"dashboard {api}/" in ln for ln in lines), lines
        r = httpx.post(f"{api}/api/v1/auth/login", data={"username": name, "password": password})
        assert r.status_code == 200, r.text
        c = httpx.Client(base_url=f"{api}/api/v1", headers={"Authorization": f"Bearer {r.json()['access_token']}"})
        clients.append(c)
        patients = c.get("/patients").json()
        assert [p["code"] for p in patients["data"]] == ["DEMO-001"]
        profiles = {p["name"]: p for p in c.get("/profiles").json()["data"]}
        t1, t2 = profiles["T1 lab (singular stretch)"], profiles["T2 lab (static pose, force)"]
        assert (
            t1["rows"] == len(lab_table("T1"))
            and t1["feasibility"]["singular_rows"]
            and not t2["feasibility"]["singular_rows"]
        )
        assert t2["has_force"] and t2["rows"] == len(lab_table("T2"))
        assert c.get("/config").json()["viewer_url"] == f"http://127.0.0.1:{ports[1]}"
        assert httpx.get(f"{api}/healthz").json()["core"] == "up"
        assert c.get("/robots/genu1/state").json()["state"] == "idle"
        page = httpx.get(f"{api}/")
        assert page.status_code == 200 and "<html" in page.text.lower()
        assert httpx.get(f"http://127.0.0.1:{ports[1]}/").status_code == 200
    finally:
        for cl in clients:
            cl.close()
        code = stop(proc, lines)
    assert code == 0, lines
    assert lines[-1] == "genu up: stopped", lines
    for port in ports[:2]:
        with pytest.raises(httpx.TransportError):
            httpx.get(f"http://127.0.0.1:{port}/", timeout=2.0)

    # a later start seeds again (as genu up does first): the same account, nothing created twice
    from backend.config import Settings
    from genu_up import _seed

    db = f"sqlite:///{tmp_path / 'xdg' / 'genu' / 'genu.db'}"
    again = _seed(Settings(database_url=db), tmp_path / "xdg" / "genu" / "demo-credentials.txt")
    assert (again.name, again.password, again.created) == (name, password, False)
    engine = make_engine(db)
    try:
        with engine.connect() as conn:
            counts = [
                conn.execute(text(f"SELECT count(*) FROM {t}")).scalar() for t in ("users", "patients", "profiles")
            ]
    finally:
        engine.dispose()
    assert counts == [1, 1, 2]


def test_genu_up_refuses_bad_ports_with_one_sentence(tmp_path):
    res = subprocess.run(
        [GENU, "up", "--port", "0"], env=environ(tmp_path, None), capture_output=True, text=True, timeout=30
    )
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "--port" in res.stderr, res
    res = subprocess.run(
        [GENU, "up", "--zenoh", "bogus"], env=environ(tmp_path, None), capture_output=True, text=True, timeout=30
    )
    assert res.returncode == 2 and "--zenoh" in res.stderr and "Traceback" not in res.stderr, res
    broken = tmp_path / "xdg" / "genu" / "zenoh"
    broken.mkdir(parents=True)
    (broken / "backend").write_text("not a credential\n")
    res = subprocess.run([GENU, "up"], env=environ(tmp_path, None), capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "user:password" in res.stderr, res


def test_genu_up_reports_a_process_that_cannot_start(tmp_path):
    """The API port already taken: genu up says so, stops the rest and exits 1."""
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        api = taken.getsockname()[1]
        res = subprocess.run(
            [
                GENU,
                "up",
                "--port",
                str(api),
                "--viewer-port",
                str(free_port()),
                "--zenoh",
                f"tcp/127.0.0.1:{free_port()}",
            ],
            env=environ(tmp_path, None),
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert res.returncode == 1, res
    assert "api exited" in res.stdout + res.stderr and res.stdout.rstrip().endswith("genu up: stopped"), res


class Output:
    """genu up's output, read on a thread from the line run_up stopped at (a full pipe would stall it)."""

    def __init__(self, proc: subprocess.Popen, lines: list[str]) -> None:
        self.proc, self.lines = proc, lines
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def wait_for(self, pattern: str, timeout: float = 60.0) -> re.Match[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for ln in list(self.lines):
                if m := re.search(pattern, ln):
                    return m
            time.sleep(0.1)
        pytest.fail(f"no line matching {pattern!r}:\n" + "\n".join(self.lines))

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=60)
        self.thread.join(timeout=5)
        assert self.proc.stdout is not None
        self.proc.stdout.close()
        return self.proc.returncode


def core_status(zport: int, credentials: Path) -> dict:
    z = zenoh.open(zenoh_config(mode="client", connect=[f"tcp/127.0.0.1:{zport}"], credentials=credentials))
    try:
        replies = [r for r in z.get("genu/genu1/cmd/status", timeout=3.0) if r.ok is not None]
        assert len(replies) == 1, "the core did not answer the backend identity"
        return json.loads(replies[0].ok.payload.to_bytes())
    finally:
        z.close()


def test_genu_up_restarts_a_killed_api_and_viewer_the_session_goes_on_and_ctrl_c_stops_it_along_its_path(tmp_path):
    ports = (free_port(), free_port(), free_port())
    api, zport = f"http://127.0.0.1:{ports[0]}", ports[2]
    proc, name, password, lines = run_up(tmp_path, ports)
    out = Output(proc, lines)
    zdir = tmp_path / "xdg" / "genu" / "zenoh"
    try:
        assert stat.S_IMODE(zdir.stat().st_mode) == 0o700
        assert all(stat.S_IMODE((zdir / f).stat().st_mode) == 0o600 for f in ("users", "backend", "viewer", "bedside"))
        token = httpx.post(f"{api}/api/v1/auth/login", data={"username": name, "password": password}).json()
        with httpx.Client(base_url=f"{api}/api/v1", headers={"Authorization": f"Bearer {token['access_token']}"}) as c:
            patient = c.get("/patients").json()["data"][0]
            profile = next(p for p in c.get("/profiles").json()["data"] if p["name"].startswith("T1"))
            body = {
                "patient_id": patient["id"],
                "profile_id": profile["id"],
                "robot": "genu1",
                "start": (datetime.now(UTC) + timedelta(minutes=1)).isoformat(),  # inside its start window
                "params": {"gain_adm": [0.004, 0.002, 0.04, 0.04], "speed_scale": 1.0},
            }
            sched = c.post("/schedules", json=body)
            assert sched.status_code == 201, sched.text
            r = c.post("/sessions", json={"schedule_id": sched.json()["id"]})
            assert r.status_code == 201 and r.json()["state"] == "running", r.text
            key, sid = r.json()["session_key"], r.json()["id"]
        api_pid = int(out.wait_for(r"started api \(pid (\d+)\)").group(1))
        viewer_pid = int(out.wait_for(r"started viewer \(pid (\d+)\)").group(1))
        before = core_status(zport, zdir / "backend")
        os.kill(api_pid, signal.SIGKILL)
        os.kill(viewer_pid, signal.SIGKILL)
        out.wait_for(r"api exited with code -9; restarting it in 1 s")
        out.wait_for(r"viewer exited with code -9; restarting it in 1 s")
        during = core_status(zport, zdir / "backend")  # the core went on, the same session
        assert during["state"] == "running" and during["session"] == key, during
        assert during["loop"]["ticks"] > before["loop"]["ticks"]
        new_pid = int(out.wait_for(r"restarted api \(pid (\d+)\)").group(1))
        assert new_pid != api_pid
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{api}/healthz", timeout=2.0).json().get("core") == "up":
                    break
            except (httpx.HTTPError, ValueError):
                pass
            time.sleep(0.2)
        else:
            pytest.fail("the restarted API did not see the core within 60 s:\n" + "\n".join(lines))
        with httpx.Client(base_url=f"{api}/api/v1", headers={"Authorization": f"Bearer {token['access_token']}"}) as c:
            seen = c.get(f"/sessions/{sid}").json()  # the restarted API labels it as it is: still running
        assert seen["state"] == "running" and seen["outcome"] is None, seen
        out.wait_for(r"restarted viewer \(pid \d+\)")
        assert httpx.get(f"http://127.0.0.1:{ports[1]}/", timeout=10).status_code == 200

        # the viewer's identity cannot e-stop (or do anything else): genu estop as the viewer is refused
        res = subprocess.run(
            [
                GENU,
                "estop",
                "--connect",
                f"tcp/127.0.0.1:{zport}",
                "--timeout",
                "1",
                "--zenoh-credentials",
                str(zdir / "viewer"),
            ],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert res.returncode == 1 and res.stderr.count("\n") == 1 and "did not confirm" in res.stderr, res
        assert core_status(zport, zdir / "backend")["state"] == "running"
    finally:
        code = out.stop()
    assert code == 0, lines
    assert any(f"stopping session {key} along its path" in ln for ln in lines), lines
    assert any(f"session {key} stopped" in ln for ln in lines), lines
    assert lines[-1] == "genu up: stopped", lines
    log = read_log(tmp_path / "xdg" / "genu" / "logs" / f"{key}.csv")
    states = [row[2] for row in log.rows]
    assert log.complete and states[-1] == "stopped", states[-5:]
    # decelerated along the DMP for about the stop ramp (1 s) before the brakes, not cut short
    assert states.count("stopping") >= 90, states.count("stopping")
