"""Faults around a running session that are not the robot's: the disk under the session log fills up.

The log lives on a real 160 KB tmpfs (mounted by the test; needs root, as on the CI machine): the core
must stop the exercise safely along the DMP (not run on unrecorded, not brake mid-motion), say why in
its status and events, and leave on disk every tick it managed to flush."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from controlcore.sessionlog import read_log
from tests.test_service import T1, Core


@contextmanager
def small_tmpfs(mnt: Path, size: str = "160k") -> Iterator[Path]:
    """A real tmpfs of ``size`` mounted on ``mnt`` (created), unmounted afterwards; skips without root."""
    mnt.mkdir(parents=True, exist_ok=True)
    res = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    with small_tmpfs(tmp_path / "logs") as mnt:  # where tests.test_service.Core keeps its logs
        yield mnt


def test_a_full_disk_stops_the_session_safely_and_says_so(tmp_path, small_disk):
    core = Core(tmp_path)
    assert core.log_dir == small_disk
    try:
        r = core.cmd("load", {"session": "s-full", "profile": T1.tolist()})
        assert r["ok"], r
        assert core.cmd("start")["ok"]
        core.wait_state("stopped", timeout=40.0)
        st = core.cmd("status")
        assert st["state"] == "stopped" and st["session"] == "s-full"
        assert "No space left on device" in st["fault"] and "session log" in st["fault"]
        kinds = [(e["kind"], e.get("to")) for e in core.events]
        assert ("log_gap", None) in kinds and ("state", "stopping") in kinds and ("state", "stopped") in kinds
        gap = next(e for e in core.events if e["kind"] == "log_gap")
        assert "No space left on device" in gap["text"]
        # it stopped along the exercise long before the end (T1 is 47.5 s), then came to rest
        moving = [s for s in core.states if s["session"] == "s-full" and s["state"] in ("running", "stopping")]
        assert 1.0 < moving[-1]["t_s"] - moving[0]["t_s"] < 20.0
        time.sleep(0.3)
        assert max(abs(v) for v in core.robot.ground_truth()[1]) < 1e-3
        log = read_log(small_disk / "s-full.csv")
        assert not log.complete  # no room for its end line: a reader knows it is cut short
        seqs = [int(row[0]) for row in log.rows]
        assert seqs and seqs == list(range(len(seqs)))  # what reached the disk is contiguous
        # a new session on a disk that is still full is stopped as well, not run unrecorded
        r = core.cmd("load", {"session": "s-full-2", "profile": T1[:300].tolist()})
        assert r["ok"], r
        start = core.cmd("start")
        if start["ok"]:
            core.wait_state("stopped", timeout=20.0)
            assert "session log" in core.cmd("status")["fault"]
    finally:
        core.close()
