"""Exercise tables from files: a table file on disk, and the lab's tables shipped with the package.

The parsing and the checks are controlcore.profiles' (no I/O there); this module only reads the bytes.
"""

from __future__ import annotations

import gzip
from importlib import resources
from pathlib import Path

from controlcore.profiles import FORCE_COLUMNS, POSE_COLUMNS, Array, TableError, parse_table

__all__ = ["LAB_TABLES", "MAX_TABLE_BYTES", "lab_table", "read_table"]

MAX_TABLE_BYTES = 64 * 1024 * 1024

# The lab's reference tables shipped with the package (shared/data/lab/README.md says what they are).
LAB_TABLES = {
    "T1": "ref_cart_TRR15_CF1_VS1",
    "T2": "ref_cart_TE0_CF1_VFS1",
    "T2_force": "ref_Fent_TE0_CF1_VFS1",
}


def read_table(path: str | Path, columns: tuple[str, ...] = POSE_COLUMNS, dt_s: float | None = None) -> Array:
    """A table file (see parse_table); refused above MAX_TABLE_BYTES or when not UTF-8 text."""
    p = Path(path)
    try:
        if p.stat().st_size > MAX_TABLE_BYTES:
            raise TableError(f"{p.name} is larger than {MAX_TABLE_BYTES // (1024 * 1024)} MB")
        text = p.read_text(encoding="utf-8-sig")  # the byte-order mark spreadsheets put before "CSV UTF-8"
    except FileNotFoundError:
        raise TableError(f"no such file: {p}") from None
    except IsADirectoryError:
        raise TableError(f"{p} is a directory, not a table") from None
    except UnicodeDecodeError:
        raise TableError(f"{p.name} is not a text table") from None
    return parse_table(text, columns, p.name, dt_s)


def lab_table(key: str) -> Array:
    """One of the lab's tables shipped with the package: "T1", "T2" or "T2_force" (dt = 0.01 s)."""
    stem = LAB_TABLES[key]
    raw = resources.files("controlcore").joinpath(f"data/{stem}.txt.gz").read_bytes()
    columns = FORCE_COLUMNS if key.endswith("force") else POSE_COLUMNS
    return parse_table(gzip.decompress(raw).decode("utf-8"), columns, f"{stem}.txt")
