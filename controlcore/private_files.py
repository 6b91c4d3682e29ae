"""Files and folders only their owner may read: modes 600 and 700 whatever the umask.

For what holds patients' data: the clinic's SQLite database (names, birth dates, notes, password hashes)
and the cores' session logs. The mode is set explicitly after creation (``chmod``), since creation modes
pass through the umask. Folders that already existed are left as they are: the database may be put in a
folder shared with other things (its file is still made 600).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import IO

FILE_MODE = 0o600
DIR_MODE = 0o700


def make_dirs(path: Path) -> None:
    """``path`` and its missing parents, each new one made 700."""
    path = Path(path)
    missing = []
    while not path.exists():
        missing.append(path)
        path = path.parent
    for p in reversed(missing):
        try:
            p.mkdir(mode=DIR_MODE)
        except FileExistsError:  # made meanwhile by another process
            continue
        os.chmod(p, DIR_MODE)


def touch(path: Path) -> None:
    """Create ``path`` empty if missing; make it 600 (an existing file too)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, FILE_MODE)
    try:
        os.fchmod(fd, FILE_MODE)
    finally:
        os.close(fd)


def create_text(path: Path) -> IO[str]:
    """A new text file (UTF-8, ``\\n`` line ends) open for writing, mode 600; FileExistsError if it exists."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, FILE_MODE)
    try:
        os.fchmod(fd, FILE_MODE)
        return open(fd, "w", encoding="utf-8", newline="\n")
    except BaseException:
        os.close(fd)
        raise
