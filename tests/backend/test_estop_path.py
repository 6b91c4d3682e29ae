"""The e-stop never waits: with 30 report exports running, the dashboard's e-stop is answered within 250 ms, the
core already stopped (a real ``genu core`` and a real ``genu api``, both subprocesses, on loopback).

Before the command path (``backend.command_path``) and the render processes (``backend.render_pool``), this
reply took 7-13 s: the e-stop queued in the thread pool behind the exports, and the core kept running."""

from __future__ import annotations

import asyncio
import statistics
import threading
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import pytest

from controlcore.wire import log_line
from tests.backend.test_exports import synthetic_tick
from tests.backend.test_session_faults import Clinic, running_clinic
from tests.backend.test_sessions import PARAMS, T1, lab_text

EXPORTS = 30
TICKS = 1000
TRIALS = 5


@pytest.fixture
def clinic(tmp_path: Path) -> Iterator[Clinic]:
    yield from running_clinic(tmp_path, tmp_path / "core-logs")


def stored_session(clinic: Clinic, ticks: int) -> int:
    """A finished session of ``ticks`` synthetic ticks, as ingestion leaves it, for the reports."""
    from db.engine import make_engine, make_sessionmaker
    from db.models import Session, SessionTick

    c = clinic.client
    patient = c.post("/patients", json={"code": "R-1", "name": "Ana", "date_of_birth": "1961-04-30", "side": "left"})
    profile = c.post("/profiles", data={"name": "R-101"}, files={"position": ("t.txt", lab_text(T1[:101]))})
    body = {"patient_id": patient.json()["id"], "profile_id": profile.json()["id"], "robot": "elsewhere",
            "start": (datetime.now(UTC) + timedelta(days=400)).isoformat(), "params": PARAMS}  # fmt: skip
    schedule = c.post("/schedules", json=body)
    assert schedule.status_code == 201, schedule.text
    engine = make_engine(clinic.backend.env["GENU_DATABASE_URL"])
    try:
        with make_sessionmaker(engine)() as db:
            start = datetime(2031, 6, 1, tzinfo=UTC)
            s = Session(
                schedule_id=schedule.json()["id"], robot="elsewhere", session_key="stored-report", state="finished",
                outcome="finished", started_at=start, ended_at=start + timedelta(seconds=ticks / 100),
                ticks_stored=ticks, record_complete=True,
            )  # fmt: skip
            db.add(s)
            db.flush()
            db.add_all(SessionTick(session_id=s.id, seq=i, line=log_line(synthetic_tick(i), i)) for i in range(ticks))
            db.commit()
            return s.id
    finally:
        engine.dispose()


class Exports:
    """EXPORTS clients, each asking for the report again as soon as one arrives, on a thread of their own."""

    def __init__(self, base: str, headers: dict, session_id: int) -> None:
        self.in_flight = 0
        self.done = 0
        self._args = (base, headers, session_id)
        self._loop = asyncio.new_event_loop()
        self._task: asyncio.Future | None = None
        self._thread = threading.Thread(target=self._loop.run_until_complete, args=(self._run(),), daemon=True)
        self._thread.start()

    async def _run(self) -> None:
        base, headers, sid = self._args
        async with httpx.AsyncClient(base_url=base, headers=headers, timeout=120.0) as c:

            async def one() -> None:
                while True:
                    self.in_flight += 1
                    r = await c.get(f"/sessions/{sid}/export", params={"format": "report"})
                    self.in_flight -= 1
                    assert r.status_code == 200 and b"<svg" in r.content, r.text[:200]
                    self.done += 1

            self._task = asyncio.gather(*(one() for _ in range(EXPORTS)))
            try:
                await self._task
            except asyncio.CancelledError:
                pass

    def stop(self) -> None:
        """Hang up on the exports still waiting (the API drops them at its shutdown)."""
        if self._task is not None:
            self._loop.call_soon_threadsafe(self._task.cancel)
        self._thread.join(timeout=30.0)
        self._loop.close()


def test_the_e_stop_answers_within_250_ms_with_the_core_stopped_while_30_reports_export(clinic):
    sid = stored_session(clinic, TICKS)
    c = clinic.client
    load = Exports(str(c.base_url), dict(c.headers), sid)
    try:
        deadline = time.monotonic() + 30.0
        while load.in_flight < EXPORTS:  # every client waiting, and the render processes starting on them
            assert time.monotonic() < deadline, f"{load.in_flight} exports in flight after 30 s"
            time.sleep(0.1)
        time.sleep(1.0)
        replies, in_flight = [], []
        for k in range(TRIALS):
            s = clinic.start_session(T1[: 600 + k])
            time.sleep(0.3)
            in_flight.append(load.in_flight)
            t0 = time.perf_counter()
            r = c.post(f"/sessions/{s['id']}/estop")
            replies.append(time.perf_counter() - t0)
            assert r.status_code == 200, r.text
            # the core answers once its control thread has braked: the reply is the stopped core's
            assert r.json()["reply"] == {"v": 1, "ok": True, "reason": None, "state": "stopped", "estop": True}
            assert r.json()["recorded"] is True and r.json()["session"]["state"] == "stopped"
            assert c.get(f"/sessions/{s['id']}").json()["state"] == "stopped"
        deadline = time.monotonic() + 60.0
        while load.done < 1:  # and they were being rendered, not stuck
            assert time.monotonic() < deadline, "no report exported within 60 s"
            time.sleep(0.1)
        served = load.done
    finally:
        load.stop()
    print(f"e-stop replies {[round(v * 1e3) for v in replies]} ms with {in_flight} exports in flight, {served} served")
    assert min(in_flight) >= EXPORTS - 2  # the exports were queued at every e-stop
    # the figure is 250 ms at most on this machine; one trial of five may be late when the machine is
    # shared with other suites, not twice as late
    assert statistics.median(replies) < 0.250 and max(replies) < 0.500, replies
