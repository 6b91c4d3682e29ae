"""Exercise tables: the lab's plain-text format and CSV with a header.

A table holds one row per control period (dt = 0.01 s unless stated) and four columns: a pose
(xm, zm, theta, psi) [m, m, rad, rad], lengths (q13, q23, q33, q42) [m] or a force reference on the
4 DOF [N, N, N·m, N·m].  Errors name the row (1-based, as an editor shows it) and the column.
"""

from __future__ import annotations

import io
import math
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["POSE_COLUMNS", "TableError", "demo_profile", "parse_table", "read_table"]

POSE_COLUMNS = ("xm", "zm", "theta", "psi")


class TableError(ValueError):
    """A table that cannot be used, with the reason in one sentence."""


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def parse_table(text: str, columns: tuple[str, ...] = POSE_COLUMNS, name: str = "table") -> NDArray[np.float64]:
    """Parse a table from text; CSV with a header when the first line holds letters, else the lab format."""
    lines = [(i + 1, ln) for i, ln in enumerate(io.StringIO(text)) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise TableError(f"{name} is empty")
    first = lines[0][1]
    header: list[str] | None = None
    sep: str | None = None
    sep = "," if "," in first else ";" if ";" in first else None
    cells0 = [c.strip() for c in (first.split(sep) if sep else first.split())]
    if all(c[:1].isalpha() and not _is_number(c) for c in cells0):
        header = [h.lower() for h in cells0]
        missing = [c for c in columns if c not in header]
        if missing:
            raise TableError(f"{name} has no column {missing[0]!r} in its header (expected {', '.join(columns)})")
        index = [header.index(c) for c in columns]
        lines = lines[1:]
        if not lines:
            raise TableError(f"{name} has a header but no rows")
    else:
        index = list(range(len(columns)))
    out = np.empty((len(lines), len(columns)))
    width = len(header) if header else len(columns)
    for k, (row, line) in enumerate(lines):
        cells = [c.strip() for c in (line.split(sep) if sep else line.split())]
        if len(cells) != width:
            raise TableError(f"{name} row {row} has {len(cells)} columns, expected {width}")
        for j, col in zip(index, range(len(columns)), strict=True):
            try:
                v = float(cells[j])
            except ValueError:
                raise TableError(f"{name} row {row} column {columns[col]} is not a number: {cells[j]!r}") from None
            if not math.isfinite(v):
                raise TableError(f"{name} row {row} column {columns[col]} is not finite: {cells[j]!r}")
            out[k, col] = v
    return out


def read_table(path: str | Path, columns: tuple[str, ...] = POSE_COLUMNS) -> NDArray[np.float64]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TableError(f"no such file: {p}") from None
    except UnicodeDecodeError:
        raise TableError(f"{p.name} is not a text table") from None
    return parse_table(text, columns, p.name)


def demo_profile() -> NDArray[np.float64]:
    """The lab's T1 exercise (ref_cart_TRR15_CF1_VS1, 47.5 s at 100 Hz), shipped with the package."""
    text = resources.files("controlcore").joinpath("data/ref_cart_TRR15_CF1_VS1.txt").read_text(encoding="utf-8")
    return parse_table(text, POSE_COLUMNS, "ref_cart_TRR15_CF1_VS1.txt")
