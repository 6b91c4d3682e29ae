"""One figure of a benchmark as a JSON line, for ``bench/report.py`` (``genu bench``).

A benchmark imports this as a sibling module (``from _record import record``: a script's own folder is on
sys.path when it runs as a script) and calls ``record`` beside each figure it prints.  Nothing is written
unless $GENU_BENCH_JSON names a file, so a benchmark run by hand prints exactly as before.
"""

from __future__ import annotations

import json
import os

ENV = "GENU_BENCH_JSON"


def _num(v: float | None) -> float | None:
    # numpy scalars are not JSON-serialisable
    return None if v is None else float(v)


def record(
    bench: str,
    figure: str,
    unit: str,
    median: float,
    p99: float | None = None,
    *,
    goal: str | None = None,
    verdict: str | None = None,
    peer: str | None = None,
    peer_median: float | None = None,
    peer_p99: float | None = None,
    note: str | None = None,
) -> None:
    """Append one figure to $GENU_BENCH_JSON, if it is set.

    ``median`` is the figure's median, or its single value when the figure is no distribution (a count, a
    speed, a ratio): the figure's name then says what it is and ``p99`` stays None.  ``goal`` is the goal as
    written (e.g. "p99 <= 150 us"), ``verdict`` "PASS" or "MISS"; ``peer`` names what the figure is compared
    with in the same run, in the same unit.  ``note`` carries printed numbers that are no column of the table.
    """
    path = os.environ.get(ENV)
    if not path:
        return
    line = {
        "bench": bench,
        "figure": figure,
        "unit": unit,
        "median": _num(median),
        "p99": _num(p99),
        "goal": goal,
        "verdict": verdict,
        "peer": peer,
        "peer_median": _num(peer_median),
        "peer_p99": _num(peer_p99),
        "note": note,
    }
    # one write of one whole line in append mode, so that lines of concurrent writers do not interleave
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(line, ensure_ascii=False) + "\n")
