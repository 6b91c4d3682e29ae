"""The flight recorder: every tick of a session, appended to a file before it is published.

Format (version 1), UTF-8 text, one file per session ``<log-dir>/<session>.csv``:

    # genu session log v1 session=<id> robot=<id> dt_s=0.01 started=<ISO 8601 UTC>
    seq,t_s,state,...            (the header: controlcore.wire.LOG_COLUMNS)
    0,12.34,running,...          (one line per tick, seq from 0 without gaps)
    # end ticks=<n> state=<final state>

Lines are flushed at least once a second and the file is fsync'ed when the session ends, so a core
killed with SIGKILL leaves a file readable up to its last flushed second; ``read_log`` and ``LogReader``
ignore a truncated last line.  A reader knows a log is complete by its ``# end`` line.

``read_log`` parses a whole file (tests, tools); the core serves its log queries with ``LogReader``, whose
cost per page does not grow with the log: it reads only the bytes appended since its last call and seeks
to a page through an index of row offsets.
"""

from __future__ import annotations

import os
import re
import threading
from array import array
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import BinaryIO

from controlcore import private_files
from controlcore.wire import LOG_COLUMNS

__all__ = [
    "FLUSH_EVERY_S",
    "LogContent",
    "LogPage",
    "LogReader",
    "SessionLog",
    "check_session_id",
    "log_path",
    "read_log",
]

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


INDEX_STRIDE = 256  # rows between two indexed byte offsets


@dataclass(frozen=True)
class LogPage:
    meta: dict[str, str]
    columns: list[str]
    start: int
    lines: list[str]  # whole tick lines from row ``start`` on
    rows: int  # the log's whole rows so far
    complete: bool  # the "# end" line was written


class LogReader:
    """Pages of one session log (growing while its session runs) from any row on.

    Explicit state: how far the file has been scanned, the byte offset of every INDEX_STRIDE-th row and the
    number of whole rows.  Each ``page`` first reads the bytes appended since the last scan (the file only
    grows), then seeks to where the last page ended (the backend asks from there) or else to the indexed
    row before its first: its cost is the new bytes and the page, not the log's length.  The rows are
    those ``read_log`` keeps (its cells counted against the header's).
    Thread-safe; ``bytes_read`` counts what it has read (a test's measure of the work per query).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self.bytes_read = 0
        self._reset(None)

    def _reset(self, inode: int | None) -> None:
        self._inode = inode
        self._scanned = 0  # bytes of whole lines scanned
        self._offsets = array("q")  # byte offset of rows 0, INDEX_STRIDE, 2 INDEX_STRIDE, ...
        self._rows = 0
        self._meta: dict[str, str] | None = None
        self._columns: list[str] = []
        self._commas = -1  # per row: the header's, once read
        self._complete = False
        self._cursor = (-1, 0)  # (row, byte offset) where the last page ended: where the next one usually starts

    def page(self, start: int, limit: int) -> LogPage:
        """Up to ``limit`` rows from row ``start``; FileNotFoundError, ValueError if not a session log."""
        if start < 0:
            raise ValueError("from must be a row number >= 0")
        with self._lock, open(self.path, "rb") as f:
            self._scan(f)
            lines: list[str] = []
            if start < self._rows:
                row, at = self._cursor
                if row != start:  # not where the last page ended: from the indexed row before it
                    row, at = start - start % INDEX_STRIDE, self._offsets[start // INDEX_STRIDE]
                f.seek(at)
                skip, want = start - row, min(limit, self._rows - start)
                read = 0
                for raw in f:
                    read += len(raw)
                    if not self._is_row(raw):
                        continue
                    if skip:
                        skip -= 1
                        continue
                    lines.append(raw[:-1].decode("utf-8"))
                    if len(lines) >= want:
                        break
                self.bytes_read += read
                self._cursor = (start + len(lines), at + read)
            return LogPage(self._meta or {}, self._columns, start, lines, self._rows, self._complete)

    def _is_row(self, raw: bytes) -> bool:
        return not raw.startswith(b"#") and raw.count(b",") == self._commas and raw.endswith(b"\n")

    def _scan(self, f: BinaryIO) -> None:
        st = os.fstat(f.fileno())
        if st.st_ino != self._inode or st.st_size < self._scanned:  # a new file under the name: start over
            self._reset(st.st_ino)
        f.seek(self._scanned)
        data = f.read(st.st_size - self._scanned)
        self.bytes_read += len(data)
        end = data.rfind(b"\n") + 1  # a last line without its newline is not whole yet
        pos = self._scanned
        for raw in data[:end].splitlines(keepends=True):
            if self._commas < 0:
                self._header(raw)
            elif raw.startswith(b"#"):
                self._complete = self._complete or raw.startswith(b"# end")
            elif raw.count(b",") == self._commas:
                if self._rows % INDEX_STRIDE == 0:
                    self._offsets.append(pos)
                self._rows += 1
            pos += len(raw)
        self._scanned = pos

    def _header(self, raw: bytes) -> None:
        text = raw.decode("utf-8").rstrip("\n")
        if self._meta is None:
            if not text.startswith("# genu session log v1"):
                raise ValueError(f"{self.path.name} is not a genu session log v1")
            self._meta = dict(kv.split("=", 1) for kv in text.split()[5:] if "=" in kv)
        else:
            self._columns = text.split(",")
            self._commas = len(self._columns) - 1
