"""The ingestion thread: copies every incomplete session's log from its core into ``session_ticks``.

Started in the app's lifespan and stopped at shutdown. Each pass (every INTERVAL_S) fetches
``genu/<robot>/log/<session_key>?from=<ticks_stored>`` and stores only ``seq >= ticks_stored``, with the
new ``ticks_stored`` in the same transaction, so a restart (or a SIGKILL) resumes where it stopped and no
line is stored twice (``(session_id, seq)`` is unique as well).
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from backend.core_link import CoreLink
from backend.crud.sessions import ingest_once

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

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ingest_once(self._sessionmaker, self._link, self._lost_since)
            except Exception as exc:  # a core or database hiccup: try again next pass
                log.warning("session log ingestion: %s", exc)
            self._stop.wait(self._interval)
