"""The ingestion thread: copies every incomplete session's log from its core into ``session_ticks``.

Started in the app's lifespan and stopped at shutdown. Each pass (every INTERVAL_S) fetches
``genu/<robot>/log/<session_key>?from=<ticks_stored>`` and stores only ``seq >= ticks_stored``, with the
new ``ticks_stored`` in the same transaction, so a restart (or a SIGKILL) resumes where it stopped and no
line is stored twice (``(session_id, seq)`` is unique as well).

A core whose liveliness token vanishes (``CoreLink.on_core_lost``) has its running sessions marked
``interrupted`` at once, on a thread of their own (``crud.sessions.interrupt``), not at the next pass: a pass
may be waiting on another core's log. The passes go on trying the interrupted sessions, and once their core
answers again store the rest of its log and take its word for how each session ended.
"""

from __future__ import annotations

import logging
import queue
import threading
from datetime import UTC, datetime
from typing import Any

from backend.core_link import CoreLink
from backend.crud.sessions import ingest_once, interrupt

log = logging.getLogger("genu.ingest")
INTERVAL_S = 0.5


class Ingestor:
    def __init__(self, sessionmaker: Any, link: CoreLink, interval_s: float = INTERVAL_S) -> None:
        self._sessionmaker = sessionmaker
        self._link = link
        self._interval = interval_s
        self._lost_since: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="genu-ingest", daemon=True)
        self._lost: queue.SimpleQueue[tuple[str, datetime] | None] = queue.SimpleQueue()
        self._interrupter = threading.Thread(target=self._interrupt, name="genu-interrupt", daemon=True)

    def start(self) -> None:
        self._link.on_core_lost(self.core_lost)
        self._thread.start()
        self._interrupter.start()

    def stop(self) -> None:
        self._stop.set()
        self._lost.put(None)
        self._thread.join(timeout=10.0)
        self._interrupter.join(timeout=10.0)

    def core_lost(self, robot: str) -> None:
        """From Zenoh's thread: hand over, never block it."""
        self._lost.put((robot, datetime.now(UTC)))

    def _interrupt(self) -> None:
        while (item := self._lost.get()) is not None:
            robot, at = item
            reason = (
                f"interrupted: the core of robot {robot!r} was lost at {at:%H:%M:%S} UTC (its process ended or its "
                "link dropped; the core brakes on its own); the rest of its log is stored when it answers again"
            )
            try:
                with self._sessionmaker() as db:
                    ids = interrupt(db, robot, reason)
            except Exception as exc:  # the database is down: again in a second, until it answers
                log.error("cannot mark the sessions of robot %r interrupted yet: %s", robot, exc)
                if not self._stop.wait(1.0):
                    self._lost.put(item)
                continue
            if ids:
                log.warning("sessions %s of robot %r interrupted: its core is gone", ids, robot)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ingest_once(self._sessionmaker, self._link, self._lost_since)
            except Exception as exc:  # a core or database hiccup: try again next pass
                log.warning("session log ingestion: %s", exc)
            self._stop.wait(self._interval)
