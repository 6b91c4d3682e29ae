"""``genu up`` as a user runs it: every process starts, the demo content exists on first run (and only
once), the printed URL and credentials work, the 3D view answers, and Ctrl-C stops everything."""

from __future__ import annotations

import re
import signal
import subprocess
import time
from pathlib import Path

import httpx
import pytest
from sqlalchemy import text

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
