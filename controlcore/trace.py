"""The trace of a run: one row per tick of what the loop read, computed and commanded (TRACE_COLUMNS).

Its own module so that the runner (controlcore.experiment) and the plots (controlcore.figures) both read it
without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["TRACE_COLUMNS", "Trace"]

Array = NDArray[np.float64]

TRACE_COLUMNS = (
    ["t_s"]
    + [f"y_ref_{c}" for c in ("xm", "zm", "theta", "psi")]
    + [f"y_{c}" for c in ("xm", "zm", "theta", "psi")]
    + [f"q_demo_{i}" for i in range(1, 5)]
    + [f"q_ref_{i}" for i in range(1, 5)]
    + [f"q_{i}" for i in range(1, 5)]
    + ["omega_min_deg", "pair_i", "pair_j", "det_jd"]
    + [f"f_eva_{i}" for i in range(1, 5)]
    + [f"f_adm_{i}" for i in range(1, 5)]
    + [f"wrench_{c}" for c in ("fx", "fy", "fz", "mx", "my", "mz")]
    + [f"patient_{c}" for c in ("xm", "zm", "theta", "psi")]
    + ["evader_active", "sing_pin"]
)


@dataclass
class Trace:
    """One row per tick, columns as TRACE_COLUMNS (units: s, m, rad, deg, N, N·m)."""

    data: Array
    diverged: bool
    reason: str | None
    wall_s: float
    direction_flips: int = 0  # the evader's direction changes within one pair (look-ahead horizon check)

    def column(self, name: str) -> Array:
        return self.data[:, TRACE_COLUMNS.index(name)]

    def columns(self, group: str) -> Array:
        """The four (or six) columns of a group: "y_ref", "y", "q_demo", "q_ref", "q", "f_eva", ..."""
        idx = [i for i, c in enumerate(TRACE_COLUMNS) if c.rsplit("_", 1)[0] == group]
        return self.data[:, idx]
