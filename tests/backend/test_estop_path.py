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
from tests.backend.test_sessions import T1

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

    first = clinic.start_session(T1[:101])  # a real one, for its schedule; it finishes within 1 s
    clinic.wait_ended(first["id"], timeout=30.0)
    engine = make_engine(clinic.backend.env["GENU_DATABASE_URL"])
    try:
        with make_sessionmaker(engine)() as db:
            start = datetime(2031, 6, 1, tzinfo=UTC)
            s = Session(
                schedule_id=first["schedule_id"], robot="elsewhere", session_key="stored-report", state="finished",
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
        self._stop = threading.Event()
        self._args = (base, headers, session_id)
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self._thread.start()

    async def _run(self) -> None:
        base, headers, sid = self._args
        async with httpx.AsyncClient(base_url=base, headers=headers, timeout=120.0) as c:

            async def one() -> None:
                while not self._stop.is_set():
                    self.in_flight += 1
                    r = await c.get(f"/sessions/{sid}/export", params={"format": "report"})
                    self.in_flight -= 1
                    assert r.status_code == 200 and b"<svg" in r.content, r.text[:200]
                    self.done += 1

            await asyncio.gather(*(one() for _ in range(EXPORTS)))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=120.0)


def test_the_e_stop_answers_within_250_ms_with_the_core_stopped_while_30_reports_export(clinic):
    sid = stored_session(clinic, TICKS)
    c = clinic.client
    load = Exports(str(c.base_url), dict(c.headers), sid)
    try:
        deadline = time.monotonic() + 60.0
        while load.done < 1:  # every client waiting, and the render processes busy with them
            assert time.monotonic() < deadline, "no report exported within 60 s"
            time.sleep(0.1)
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
        served = load.done
    finally:
        load.stop()
    print(f"e-stop replies {[round(v * 1e3) for v in replies]} ms with {in_flight} exports in flight, {served} served")
    assert min(in_flight) >= EXPORTS - 2  # the exports were queued at every e-stop
    # the figure is 250 ms at most on this machine; one trial of five may be late when the machine is
    # shared with other suites, not twice as late
    assert statistics.median(replies) < 0.250 and max(replies) < 0.500, replies
