"""The session commands' own path (e-stop, stop, pause, resume): nothing else the API does can delay them.

What delayed them, and what this path does instead:

* the anyio thread pool (``main.API_THREADS``) runs the plain ``def`` endpoints and every token lookup: 30
  report exports filled it and an e-stop queued behind them for 7-13 s. The command handlers are ``async``;
  the core is queried through Zenoh's own callback (``CoreLink.command_async``), on its real-time priority;
  their database work (the session's robot, a token not in the token cache, the record of the command) runs
  on this path's own COMMAND_THREADS threads, on an engine of its own with as many connections, so neither a
  saturated thread pool nor an exhausted connection pool can hold them;
* the GIL: work that computes in the API process delays every thread of it, the event loop's too; the
  exports are rendered in worker processes (``backend.render_pool``);
* the record: the core is commanded first; the command is then recorded (the session's state, the audit
  row) for at most RECORD_WAIT_S before the reply goes out anyway, saying whether it was (``recorded``):
  a database that is slow or down never holds up the answer to an e-stop (the record is still completed
  when the database answers).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

from sqlalchemy.exc import SQLAlchemyError

from backend.core_link import CoreLink
from backend.crud import sessions as crud
from backend.crud.errors import Conflict
from backend.schemas.sessions import CommandReply, SessionPublic
from backend.token_cache import Principal
from db.engine import make_engine, make_sessionmaker

log = logging.getLogger("genu.commands")
T = TypeVar("T")

COMMAND_THREADS = 2
RECORD_WAIT_S = 0.5


class CommandPath:
    def __init__(self, database_url: str) -> None:
        self.engine = make_engine(database_url, pool_size=COMMAND_THREADS, max_overflow=0)
        self.sessionmaker = make_sessionmaker(self.engine)
        self._pool = ThreadPoolExecutor(COMMAND_THREADS, thread_name_prefix="genu-command")
        # session id -> the session as last read or recorded here (robot and key never change)
        self._known: dict[int, SessionPublic] = {}

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` on this path's threads."""
        return await asyncio.get_running_loop().run_in_executor(self._pool, fn, *args)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        self.engine.dispose()

    def _read(self, session_id: int) -> SessionPublic:
        with self.sessionmaker() as db:
            return SessionPublic.model_validate(crud.command_target(db, session_id))

    def _record(self, actor: Principal, session_id: int, verb: str, state: str) -> SessionPublic:
        with self.sessionmaker() as db:
            return SessionPublic.model_validate(crud.record_command(db, actor, session_id, verb, state))

    async def forward(self, link: CoreLink, actor: Principal, session_id: int, verb: str) -> CommandReply:
        """Send ``verb`` to the session's robot; an e-stop goes out before any check. Raises NotFound,
        Conflict (the session has ended), CoreRefused, CoreUnreachable."""
        known = self._known.get(session_id)
        if known is None or verb != "estop":
            known = self._known[session_id] = await self.run(self._read, session_id)
        if verb != "estop":
            if known.outcome is not None:
                raise Conflict("session", f"session {known.id} has ended ({known.outcome})")
            st = await link.command_async(known.robot, "status")
            if st.get("session") != known.session_key:
                raise crud.CoreRefused(
                    f"robot {known.robot!r} is on session {st.get('session')!r}, not {known.session_key!r}"
                )
        r = await link.command_async(known.robot, verb)
        if not r.get("ok"):
            raise crud.CoreRefused(f"robot {known.robot!r} refused {verb}: {r.get('reason')}")
        record = asyncio.ensure_future(self.run(self._record, actor, session_id, verb, r["state"]))
        try:
            session = self._known[session_id] = await asyncio.wait_for(asyncio.shield(record), RECORD_WAIT_S)
        except (TimeoutError, SQLAlchemyError) as exc:
            log.warning("%s of session %s obeyed but not recorded yet: %r", verb, session_id, exc)
            record.add_done_callback(_log_failure)
            state = r["state"] if known.outcome is None else known.state
            return CommandReply(session=known.model_copy(update={"state": state}), reply=r, recorded=False)
        return CommandReply(session=session, reply=r, recorded=True)


def _log_failure(task: asyncio.Future) -> None:
    if not task.cancelled() and task.exception() is not None:
        log.error("a session command could not be recorded: %r", task.exception())
