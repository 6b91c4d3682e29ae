"""Session logs only their owner may read: files 600, new folders 700, whatever the umask.

The logs are patients' data (every tick of their exercise). The modes are set explicitly after creation
(creation modes pass through the umask); folders that already existed are left as they are. (``db``
has its own ``db.private_files`` for the database: the layers keep db and controlcore apart.)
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


def create_text(path: Path) -> IO[str]:
    """A new text file (UTF-8, ``\\n`` line ends) open for writing, mode 600; FileExistsError if it exists."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, FILE_MODE)
    try:
        os.fchmod(fd, FILE_MODE)
        return open(fd, "w", encoding="utf-8", newline="\n")
    except BaseException:
        os.close(fd)
        raise
