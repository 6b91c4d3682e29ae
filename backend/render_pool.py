"""The exports, summaries and series of sessions, computed in worker processes.

Each parses thousands of stored ticks (a report also plots them with matplotlib: about a second of CPU for a
10-minute session). In the API's process that CPU time is taken under the GIL from every other thread and
from the event loop, so 30 report exports at once delayed an e-stop by seconds. Here RENDER_PROCESSES
worker processes do it, each with a database connection of its own, at a lower CPU priority (nice
+RENDER_NICE) than the API; the API process awaits the result without holding a thread. At most
RENDER_PROCESSES run at once; further requests wait their turn as coroutines (costing nothing).

The workers are spawned, not forked (the API process runs Zenoh's and uvicorn's threads), on the first
request, and last as long as the API: one whose API process has died (SIGKILL leaves no time to stop them)
exits within PARENT_CHECK_S.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from backend.crud.errors import NotFound

RENDER_PROCESSES = 2
RENDER_NICE = 10
PARENT_CHECK_S = 1.0

_sessionmaker: Any = None  # in a worker: its own engine's sessions


def _start_worker(database_url: str) -> None:
    from db.engine import make_engine, make_sessionmaker

    global _sessionmaker
    os.nice(RENDER_NICE)
    threading.Thread(target=_exit_with, args=(os.getppid(),), name="genu-render-parent", daemon=True).start()
    _sessionmaker = make_sessionmaker(make_engine(database_url, pool_size=1, max_overflow=0))


def _exit_with(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_CHECK_S)
    os._exit(0)


def _compute(session_id: int, what: str, arg: Any) -> tuple[bool, Any]:
    """In a worker: (True, the export's bytes or the summary's or series' dict), or (False, None) for an
    unknown session (NotFound does not survive pickling: its constructor takes two arguments)."""
    from backend import exports, records

    with _sessionmaker() as db:
        try:
            if what == "export":
                return True, exports.render(db, session_id, arg)
            record = records.load(db, session_id, records.ANALYSIS)
            return True, records.summary(record) if what == "summary" else records.series(record, arg)
        except NotFound:
            return False, None


class RenderPool:
    def __init__(self, database_url: str, processes: int = RENDER_PROCESSES) -> None:
        self._pool = ProcessPoolExecutor(
            processes,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_start_worker,
            initargs=(database_url,),
        )

    async def run(self, session_id: int, what: str, arg: Any) -> Any:
        """``what`` of the session: "export" (``arg`` the format; bytes), "summary" or "series" (``arg`` the
        points; a dict). NotFound for an unknown session."""
        found, out = await asyncio.wrap_future(self._pool.submit(_compute, session_id, what, arg))
        if not found:
            raise NotFound("session", session_id)
        return out

    def close(self) -> None:
        stop_workers(self._pool)


def stop_workers(pool: ProcessPoolExecutor) -> None:
    """Shut ``pool`` down now: what waits is dropped and what runs is killed (a render or a rehearsal writes
    nothing, so nothing is lost; waiting would hold the API's exit for seconds). ``terminate_workers`` comes
    with Python 3.14; until then the executor's own table of its processes."""
    processes = list((pool._processes or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        p.terminate()
