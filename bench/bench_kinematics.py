"""Latency of the kinematics on the 100 Hz control tick and on whole exercise tables.

Run from the repository root:  .venv/bin/python bench/bench_kinematics.py
Lab tables are read from ../shared/data/lab beside the repository (override the shared folder with
$GENU_SHARED).  Every measurement is one call timed with time.perf_counter_ns (GC left enabled, as
on the real tick); the table reports the median and the 99th percentile against the goal.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from _record import record  # noqa: E402

from controlcore import kinematics as kin  # noqa: E402


def shared_dir() -> Path:
    env = os.environ.get("GENU_SHARED")
    return Path(env) if env else REPO.parent / "shared"


def time_calls(calls: list[Callable[[], object]], warmup: int = 50) -> np.ndarray:
    """Run each callable once (after `warmup` untimed calls of the first ones); durations in ns."""
    for f in calls[:warmup]:
        f()
    out = np.empty(len(calls), dtype=np.int64)
    clock = time.perf_counter_ns
    for k, f in enumerate(calls):
        t0 = clock()
        f()
        out[k] = clock() - t0
    return out


def row(name: str, ns: np.ndarray, goal: float, unit: str, note: str | None = None) -> str:
    scale = {"us": 1e3, "ms": 1e6}[unit]
    med, p99 = np.median(ns) / scale, np.percentile(ns, 99) / scale
    verdict = "PASS" if med <= goal else "MISS"
    record(
        "bench_kinematics",
        name,
        unit,
        med,
        p99,
        goal=f"median <= {goal:g} {unit}",
        verdict=verdict,
        note=f"{len(ns)} calls" + (f"; {note}" if note else ""),
    )
    return f"{name:<50} {len(ns):>7} {med:>10.2f} {p99:>10.2f} {'<= ' + f'{goal:g}':>8} {unit:<3} {verdict}"


def main() -> None:
    lab = shared_dir() / "data" / "lab"
    t1 = np.loadtxt(lab / "ref_cart_TRR15_CF1_VS1.txt")
    t2 = np.loadtxt(lab / "ref_cart_TE0_CF1_VFS1.txt")

    # (a) the tick's scalar path at one pose (T2 static, paper values)
    pose = (0.05, 0.73, 0.07, -0.02)
    a = time_calls([lambda: kin.evaluate_pose(pose)] * 20000)

    # (b) FK as on a 100 Hz loop walking T1: guess = previous row's pose, q = IK of the current row
    q1 = kin.inverse_kinematics(t1)
    walk = [(q1[k], t1[k - 1]) for k in range(1, len(t1))]
    calls = [lambda q=q, g=g: kin.forward_kinematics(q, g) for q, g in walk] * 3
    b = time_calls(calls)
    iters = np.array([kin.forward_kinematics(q, g).iterations for q, g in walk])

    # (c) every index on the whole 8001-row T2 table
    def all_indices() -> None:
        kin.inverse_kinematics(t2)
        kin.jacobian(t2)
        kin.det_jd(t2)
        kin.omega_min(kin.omega_angles(t2))

    c = time_calls([all_indices] * 50, warmup=3)

    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(
        f"python {platform.python_version()}  numpy {np.__version__}  "
        f"CPUs {os.cpu_count()} (usable {usable})  {platform.machine()}"
    )
    print(f"{'benchmark':<50} {'calls':>7} {'median':>10} {'p99':>10} {'goal':>8}")
    print(row("(a) evaluate_pose, one pose", a, 20, "us"))
    newton = f"Newton iterations per row: mean {iters.mean():.2f}, max {iters.max()}"
    print(row(f"(b) forward_kinematics, T1 walk ({len(walk)} rows x3)", b, 50, "us", note=newton))
    print(row(f"(c) all indices, T2 table ({len(t2)} rows)", c, 50, "ms"))
    print(f"    (b) {newton}")


if __name__ == "__main__":
    main()
