"""Exercise tables: the lab's plain-text format and CSV with a header.

A table holds one row per control period and four columns: a pose (xm, zm, theta, psi) [m, m, rad, rad]
or a force reference on the 4 DOF (f_xm, f_zm, m_theta, m_psi) [N, N, N·m, N·m].  The lab's format has no
header and no time column, so its period is the one the caller states (0.01 s for the lab's files).  A CSV
header may add a time column (``t``, ``t_s`` or ``time``), whose step must then equal that period.  Errors
name the row (the file's line, as an editor shows it) and the column.
"""

from __future__ import annotations

import gzip
import io
import math
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "FORCE_COLUMNS",
    "LAB_TABLES",
    "POSE_COLUMNS",
    "TableError",
    "lab_table",
    "parse_table",
    "read_table",
]

POSE_COLUMNS = ("xm", "zm", "theta", "psi")
FORCE_COLUMNS = ("f_xm", "f_zm", "m_theta", "m_psi")
TIME_COLUMNS = ("t", "t_s", "time")
MAX_TABLE_BYTES = 64 * 1024 * 1024

# The lab's reference tables shipped with the package (shared/data/lab/README.md says what they are).
LAB_TABLES = {
    "T1": "ref_cart_TRR15_CF1_VS1",
    "T2": "ref_cart_TE0_CF1_VFS1",
    "T2_force": "ref_Fent_TE0_CF1_VFS1",
}

Array = NDArray[np.float64]


class TableError(ValueError):
    """A table that cannot be used, with the reason in one sentence."""


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _split(line: str, sep: str | None) -> list[str]:
    return [c.strip() for c in (line.split(sep) if sep else line.split())]


def parse_table(
    text: str, columns: tuple[str, ...] = POSE_COLUMNS, name: str = "table", dt_s: float | None = None
) -> Array:
    """Parse a table; CSV with a header when the first line is all names, else the lab format.

    With ``dt_s``, a time column in the header must advance by dt_s (to 1 µs) from row to row.
    """
    # Universal newlines: a CR-only file (old Mac, some spreadsheets) has as many rows as an editor shows,
    # as read_table's text mode already gave; uploads and inline tables arrive as untranslated text.
    lines = [
        (i + 1, ln)
        for i, ln in enumerate(io.StringIO(text, newline=None))
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not lines:
        raise TableError(f"{name} is empty")
    first = lines[0][1]
    sep = "," if "," in first else ";" if ";" in first else None
    cells0 = _split(first, sep)
    t_index: int | None = None
    if all(c[:1].isalpha() and not _is_number(c) for c in cells0):
        header = [h.lower() for h in cells0]
        missing = [c for c in columns if c not in header]
        if missing:
            raise TableError(f"{name} has no column {missing[0]!r} in its header (expected {', '.join(columns)})")
        index = [header.index(c) for c in columns]
        t_index = next((header.index(c) for c in TIME_COLUMNS if c in header), None)
        width = len(header)
        lines = lines[1:]
        if not lines:
            raise TableError(f"{name} has a header but no rows")
    else:
        index = list(range(len(columns)))
        width = len(columns)
    out = np.empty((len(lines), len(columns)))
    check_time = t_index is not None and dt_s is not None
    labels = list(columns) + ["time"]
    cols = index + ([t_index] if check_time else [])
    t_prev = math.nan
    for k, (row, line) in enumerate(lines):
        cells = _split(line, sep)
        if len(cells) != width:
            raise TableError(f"{name} row {row} has {len(cells)} columns, expected {width}")
        for col, j in enumerate(cols):
            try:
                v = float(cells[j])
            except ValueError:
                raise TableError(f"{name} row {row} column {labels[col]} is not a number: {cells[j][:20]!r}") from None
            if not math.isfinite(v):
                raise TableError(f"{name} row {row} column {labels[col]} is not finite: {cells[j]!r}")
            if col < len(columns):
                out[k, col] = v
            else:
                if k > 0 and abs(v - t_prev - dt_s) > 1e-6:  # type: ignore[operator]
                    raise TableError(
                        f"{name} row {row} column time steps by {v - t_prev:.6g} s where the period is {dt_s:g} s "
                        "(give the table's period with --dt)"
                    )
                t_prev = v
    return out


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
