"""The flight recorder: every tick of a session, appended to a file before it is published.

Format (version 1), UTF-8 text, one file per session ``<log-dir>/<session>.csv``:

    # genu session log v1 session=<id> robot=<id> dt_s=0.01 started=<ISO 8601 UTC>
    seq,t_s,state,...            (the header: controlcore.wire.LOG_COLUMNS)
    0,12.34,running,...          (one line per tick, seq from 0 without gaps)
    # end ticks=<n> state=<final state>

Lines are flushed at least once a second and the file is fsync'ed when the session ends, so a core
killed with SIGKILL leaves a file readable up to its last flushed second; ``read_log`` ignores a
truncated last line.  A reader knows a log is complete by its ``# end`` line.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from controlcore import private_files
from controlcore.wire import LOG_COLUMNS

__all__ = ["FLUSH_EVERY_S", "LogContent", "SessionLog", "check_session_id", "log_path", "read_log"]

FLUSH_EVERY_S = 1.0
_SESSION_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def check_session_id(session: object) -> str:
    """``session`` as a session id, or ValueError (it comes from a request: any JSON value)."""
    if not isinstance(session, str) or not _SESSION_ID.fullmatch(session):
        raise ValueError("session id must be 1-64 letters, digits, '_', '.' or '-', starting with a letter or digit")
    return session


def log_path(log_dir: Path, session: str) -> Path:
    return Path(log_dir) / f"{check_session_id(session)}.csv"


class SessionLog:
    """Appends tick lines; ``flush_due`` and ``close`` keep the durability promises above."""

    def __init__(self, log_dir: Path, session: str, robot: str, dt_s: float, now_s: float) -> None:
        self.session = session
        self.path = log_path(log_dir, session)
        private_files.make_dirs(self.path.parent)  # 700: the logs are patients' data
        self._f = private_files.create_text(self.path)  # 600; never overwrite a session's log
        started = datetime.now(UTC).isoformat(timespec="milliseconds")
        try:
            self._f.write(f"# genu session log v1 session={session} robot={robot} dt_s={dt_s:g} started={started}\n")
            self._f.write(",".join(LOG_COLUMNS) + "\n")
            self._f.flush()
        except OSError:
            self.abandon()
            raise
        self._last_flush = now_s
        self.ticks = 0

    def append(self, line: str) -> None:
        self._f.write(line)
        self._f.write("\n")
        self.ticks += 1

    def flush_due(self, now_s: float) -> None:
        if now_s - self._last_flush >= FLUSH_EVERY_S:
            self._f.flush()
            self._last_flush = now_s

    def abandon(self) -> None:
        """Close the file without its end line, after a write failed: what reached the disk stays."""
        try:
            self._f.close()
        except OSError:
            pass  # the buffered tail cannot be written either: the log ends at the last flush

    def close(self, final_state: str) -> None:
        self._f.write(f"# end ticks={self.ticks} state={final_state}\n")
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()


@dataclass(frozen=True)
class LogContent:
    meta: dict[str, str]
    columns: list[str]
    rows: list[list[str]]
    complete: bool  # the "# end" line was written


def read_log(path: Path) -> LogContent:
    """Parse a session log; a last line without its newline (a crash mid-write) is left out."""
    text = Path(path).read_text(encoding="utf-8")
    lines = text.split("\n")
    if lines and lines[-1] != "":
        lines = lines[:-1]  # truncated by a kill: not a whole line
    if not lines or not lines[0].startswith("# genu session log v1"):
        raise ValueError(f"{Path(path).name} is not a genu session log v1")
    meta = dict(kv.split("=", 1) for kv in lines[0].split()[5:] if "=" in kv)
    columns = lines[1].split(",") if len(lines) > 1 else []
    rows, complete = [], False
    for ln in lines[2:]:
        if ln.startswith("# end"):
            complete = True
        elif ln and not ln.startswith("#"):
            cells = ln.split(",")
            if len(cells) == len(columns):
                rows.append(cells)
    return LogContent(meta, columns, rows, complete)
