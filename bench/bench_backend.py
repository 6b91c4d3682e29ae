"""Upload + feasibility of the lab's 8001-row T2 table against a running ``genu api`` on SQLite.

Run from the repository root:  .venv/bin/python bench/bench_backend.py [--uploads 20]
Starts ``genu api`` (the venv's console script) on a free port with a throw-away SQLite database in a temp
folder, makes a therapist with ``genu admin create-user``, logs in, then POSTs /api/v1/profiles N times
(same name: versions 1..N), each timed end to end from the client with time.perf_counter_ns (parse, limits,
Omega_min and det J_D over 8001 rows, storage and the audit row, plus HTTP). Prints median and p99 against
the 300 ms goal. The table is ../shared/data/lab/ref_cart_TE0_CF1_VFS1.txt ($GENU_SHARED overrides the
shared folder), or the copy shipped in controlcore when that folder is absent.
"""

from __future__ import annotations

import argparse
import gzip
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _api import login, running_api
from _record import record

REPO = Path(__file__).resolve().parents[1]
GOAL_MS = 300.0
T2 = "ref_cart_TE0_CF1_VFS1.txt"


def t2_bytes() -> bytes:
    shared = Path(os.environ.get("GENU_SHARED") or REPO.parent / "shared")
    path = shared / "data" / "lab" / T2
    if path.is_file():
        return path.read_bytes()
    return gzip.decompress((REPO / "controlcore" / "data" / f"{Path(T2).stem}.txt.gz").read_bytes())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uploads", type=int, default=20)
    args = ap.parse_args()
    table = t2_bytes()
    times_ms: list[float] = []
    with (
        tempfile.TemporaryDirectory() as tmp,
        running_api(f"sqlite:///{tmp}/bench.db", tmp) as (base, _pid),
        login(base) as client,
    ):
        for _ in range(args.uploads + 1):  # the first is a warm-up, not counted
            t0 = time.perf_counter_ns()
            r = client.post("/profiles", data={"name": "T2"}, files={"position": (T2, table)})
            times_ms.append((time.perf_counter_ns() - t0) / 1e6)
            if r.status_code != 201:
                raise SystemExit(f"upload failed: {r.status_code} {r.text[:200]}")
        report = r.json()
    t = np.array(times_ms[1:])
    med, p99 = float(np.median(t)), float(np.percentile(t, 99))
    f = report["feasibility"]
    print(f"genu api on SQLite: POST /api/v1/profiles, T2 ({report['rows']} rows, {len(table) / 1024:.0f} KiB)")
    print(f"  uploads timed: {len(t)} (after 1 warm-up); last version {report['version']}")
    print(f"  feasibility: ok={f['ok']} omega_min={f['omega_min_deg']:.3f} deg |det J_D|min={f['det_jd_min']:.4f}")
    print(f"  median {med:7.1f} ms   p99 {p99:7.1f} ms   max {t.max():7.1f} ms   goal <= {GOAL_MS:.0f} ms: "
          f"{'met' if p99 <= GOAL_MS else 'MISSED'}")  # fmt: skip
    record(
        "bench_backend",
        f"POST /api/v1/profiles, T2 ({report['rows']} rows), SQLite",
        "ms",
        med,
        p99,
        goal=f"p99 <= {GOAL_MS:.0f} ms",
        verdict="PASS" if p99 <= GOAL_MS else "MISS",
        note=f"{len(t)} uploads after 1 warm-up, max {t.max():.1f} ms; feasibility ok={f['ok']} "
        f"omega_min={f['omega_min_deg']:.3f} deg |det J_D|min={f['det_jd_min']:.4f}",
    )
    return 0 if p99 <= GOAL_MS else 1


if __name__ == "__main__":
    sys.exit(main())
