"""``genu core`` as its own process: started, commanded over Zenoh, killed; its flight recorder survives."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest
import zenoh

from controlcore.service import zenoh_config
from controlcore.sessionlog import read_log
from controlcore.tables import lab_table
from tests.test_cli import GENU, assert_usage_error, genu
from tests.test_service import free_port

T1 = lab_table("T1")


def start_core(tmp_path, port: int) -> subprocess.Popen:
    return subprocess.Popen(
        [
            GENU,
            "core",
            "--robot",
            "proc",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--log-dir",
            str(tmp_path / "logs"),
            "--patient",
            "none",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def connect(port: int) -> zenoh.Session:
    z = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        replies = list(z.get("genu/proc/cmd/status", timeout=1.0))
        if replies and replies[0].ok is not None:
            return z
        time.sleep(0.1)
    raise AssertionError("the core did not answer status within 20 s")


def cmd(z: zenoh.Session, verb: str, payload: dict | None = None) -> dict:
    body = None if payload is None else json.dumps(payload)
    return json.loads(next(iter(z.get(f"genu/proc/cmd/{verb}", payload=body, timeout=10))).ok.payload.to_bytes())


def test_sigkill_mid_session_leaves_a_log_readable_to_the_last_flushed_second(tmp_path):
    port = free_port()
    proc = start_core(tmp_path, port)
    try:
        z = connect(port)
        assert cmd(z, "load", {"session": "killed", "profile": T1.tolist()})["ok"]
        assert cmd(z, "start")["ok"]
        time.sleep(3.5)
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=10)
        z.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    log = read_log(tmp_path / "logs" / "killed.csv")
    assert not log.complete  # no "# end": it was killed
    n = len(log.rows)
    assert 200 <= n <= 360  # flushed at least once a second of the ~3.5 s it ran
    seqs = [int(r[0]) for r in log.rows]
    assert seqs == list(range(n))  # every tick up to the last flush, none twice, no gap


def test_sigterm_closes_the_log_and_reports(tmp_path):
    port = free_port()
    proc = start_core(tmp_path, port)
    try:
        z = connect(port)
        assert cmd(z, "load", {"session": "term", "profile": T1.tolist()})["ok"]
        assert cmd(z, "start")["ok"]
        time.sleep(1.0)
        z.close()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    assert proc.returncode == 0
    assert "stopped after" in out
    log = read_log(tmp_path / "logs" / "term.csv")
    assert log.complete and len(log.rows) >= 90


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (("core", "--robot", "a/b"), "robot id"),
        (("core", "--zenoh-config", "/nonexistent.json5"), "no such Zenoh config"),
        (("core", "--start-pose", "0", "-1", "0", "0"), "inverse kinematics"),
        (("core", "--patient", "kick"), "patient"),
    ],
)
def test_core_bad_arguments_exit_2(args, fragment):
    assert_usage_error(genu(*args), fragment)
