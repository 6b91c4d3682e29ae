"""Exercise tables: the lab's plain-text format and CSV with a header, parsed from text and checked.

A table holds one row per control period and four columns: a pose (xm, zm, theta, psi) [m, m, rad, rad]
or a force reference on the 4 DOF (f_xm, f_zm, m_theta, m_psi) [N, N, N·m, N·m].  The lab's format has no
header and no time column, so its period is the one the caller states (0.01 s for the lab's files).  A CSV
header may add a time column (``t``, ``t_s`` or ``time``), whose step must then equal that period.  Errors
name the row (the file's line, as an editor shows it) and the column.
"""

from __future__ import annotations

import io
import math

import numpy as np
from numpy.typing import NDArray

from controlcore.kinematics import check_pose, inverse_kinematics, limit_violations
from controlcore.kinematics import within_limits as kinematics_within_limits

__all__ = [
    "FORCE_COLUMNS",
    "POSE_COLUMNS",
    "TableError",
    "parse_table",
    "reference_lengths",
    "validate_profile",
]

POSE_COLUMNS = ("xm", "zm", "theta", "psi")
FORCE_COLUMNS = ("f_xm", "f_zm", "m_theta", "m_psi")
TIME_COLUMNS = ("t", "t_s", "time")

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
    labels = list(columns) + ["time"]
    # the time column is read only to be checked against a given period
    cols = index if t_index is None or dt_s is None else [*index, t_index]
    period = math.nan if dt_s is None else dt_s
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
                if k > 0 and abs(v - t_prev - period) > 1e-6:
                    raise TableError(
                        f"{name} row {row} column time steps by {v - t_prev:.6g} s where the period is {period:g} s "
                        "(give the table's period with --dt)"
                    )
                t_prev = v
    return out


def validate_profile(profile: Array, within_limits: bool = False) -> None:
    """Raise ValueError naming the first row (1-based) that is not an assemblable pose, or (with
    ``within_limits``) that leaves the actuator ranges or joint limits."""
    if profile.ndim != 2 or profile.shape[1] != 4 or len(profile) == 0:
        raise ValueError(f"a position profile has shape (N, 4) with N >= 1, got {profile.shape}")
    for row, y in enumerate(profile):
        try:
            check_pose(y)
        except ValueError as exc:
            raise ValueError(f"row {row + 1}: {exc}") from None
    if within_limits:
        ok = kinematics_within_limits(profile)
        if not ok.all():
            row = int(np.flatnonzero(~ok)[0])
            raise ValueError(f"row {row + 1}: {limit_violations(profile[row])[0]}")


def reference_lengths(profile: Array, dt_s: float) -> tuple[Array, Array]:
    """q_ref = IK(y_ref) per row [m] and its central-difference rate [m/s]."""
    validate_profile(profile)
    q = inverse_kinematics(profile)
    qd = np.gradient(q, dt_s, axis=0) if len(q) > 1 else np.zeros_like(q)
    return q, qd
