"""The SQLite database only its owner may read: file 600, new folders 700, whatever the umask.

It holds patients' names, birth dates and notes, and the password hashes. The modes are set explicitly
after creation (creation modes pass through the umask). A folder that already existed is left as it is:
the database may be put in a folder shared with other things. (``controlcore.private_files`` does the
same for the session logs; the layers keep db and controlcore apart.)
"""

from __future__ import annotations

import os
from pathlib import Path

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
