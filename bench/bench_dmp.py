"""genu's DMP step against movement_primitives' DMP step, side by side on the lab's T1 table.

Runs in the bench environment (bench/requirements.txt), from the repository root:

    python3.11 -m venv .venv-bench
    .venv-bench/bin/pip install -r requirements.lock
    .venv-bench/bin/pip install --no-deps -e .
    .venv-bench/bin/pip install -r bench/requirements.txt
    .venv-bench/bin/python bench/bench_dmp.py

Both DMPs learn the same demonstration, T1 (4 DOF, dt = 0.01 s):
  * genu: ``DMP(design_msd(0.001, 0.2), dt_s=0.01).fit(T1)``, its default BASIS_PER_S = 10 basis
    functions per second of demonstration (475 for T1);
  * movement_primitives: ``DMP(n_dims=4, execution_time=(T-1) dt, dt=0.01, n_weights_per_dim=475)``
    with ``imitate(t, T1)`` and ``configure(start_y, goal_y)``; and, for reference, the same at its
    default n_weights_per_dim.

What is timed is one online step, what a 100 Hz loop calls once per period: genu's ``DMP.step(f_c)``
(f_c a 4-vector, zero here, as the controller passes its coupling force) and movement_primitives'
``DMP.step(last_y, last_yd)`` (its per-step integration, fed back its own last output, no coupling;
its fastest step function the install offers, rk4-cython when its Cython extension was built).  Each
whole trajectory is stepped RUNS times from reset, the runs of the implementations interleaved, every
step timed alone with time.perf_counter_ns (GC left enabled, as on the real tick), after one untimed
warm-up run each.  The reproduction
RMS error is the first run's positions against the demonstration, per DOF.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from _record import record  # noqa: E402

from controlcore.dmp import DMP as GenuDMP  # noqa: E402
from controlcore.dmp import design_msd  # noqa: E402
from controlcore.tables import lab_table  # noqa: E402

try:
    from movement_primitives.dmp import DMP as MPDMP
except ImportError as exc:  # the main .venv does not have it, by design
    sys.exit(f"movement_primitives is not importable ({exc}); run this with .venv-bench (see the docstring)")

DT_S = 0.01
RUNS = 3
GOAL_RATIO = 0.5  # genu median <= GOAL_RATIO x movement_primitives' median (same number of weights)


@dataclass
class Result:
    name: str
    weights: int
    ns: np.ndarray  # every timed step [ns]
    traj: np.ndarray  # first run's positions (T, n), row 0 the start
    fit_s: float


def mp_step_function() -> str:
    """The fastest of the step functions documented for DMP.step that this install offers."""
    try:
        import movement_primitives.dmp_fast  # noqa: F401  (built from the sdist's Cython source)
    except ImportError:
        return "rk4"
    return "rk4-cython"


def fit_genu(demo: np.ndarray) -> tuple[GenuDMP, float]:
    t0 = time.perf_counter()
    dmp = GenuDMP(design_msd(0.001, 0.2), dt_s=DT_S).fit(demo)
    return dmp, time.perf_counter() - t0


def fit_mp(demo: np.ndarray, n_weights: int | None) -> tuple[MPDMP, float]:
    rows, n_dof = demo.shape
    kwargs = {} if n_weights is None else {"n_weights_per_dim": n_weights}
    t0 = time.perf_counter()
    dmp = MPDMP(n_dims=n_dof, execution_time=(rows - 1) * DT_S, dt=DT_S, **kwargs)
    dmp.imitate(np.arange(rows) * DT_S, demo)
    dmp.configure(start_y=demo[0].copy(), goal_y=demo[-1].copy())
    return dmp, time.perf_counter() - t0


def genu_runner(dmp: GenuDMP, n_steps: int) -> Callable[[np.ndarray, np.ndarray | None], None]:
    f_c = np.zeros(dmp.y0_.size)

    def run(ns: np.ndarray, traj: np.ndarray | None) -> None:
        dmp.reset()
        step, clock = dmp.step, time.perf_counter_ns
        if traj is not None:
            traj[0] = dmp.y
        for i in range(n_steps):
            t0 = clock()
            y = step(f_c)
            ns[i] = clock() - t0
            if traj is not None:
                traj[i + 1] = y

    return run


def mp_runner(dmp: MPDMP, n_steps: int, step_function: str) -> Callable[[np.ndarray, np.ndarray | None], None]:
    def run(ns: np.ndarray, traj: np.ndarray | None) -> None:
        dmp.reset()
        y, yd = dmp.start_y.copy(), dmp.start_yd.copy()
        step, clock = dmp.step, time.perf_counter_ns
        if traj is not None:
            traj[0] = y
        for i in range(n_steps):
            t0 = clock()
            y, yd = step(y, yd, step_function=step_function)
            ns[i] = clock() - t0
            if traj is not None:
                traj[i + 1] = y

    return run


def measure(runners: dict[str, Callable[[np.ndarray, np.ndarray | None], None]], rows: int, n_dof: int):
    n_steps = rows - 1
    scratch = np.empty(n_steps, dtype=np.int64)
    for run in runners.values():  # warm-up: one whole untimed run each (< 0.5 s)
        run(scratch, None)
    ns = {k: np.empty((RUNS, n_steps), dtype=np.int64) for k in runners}
    traj = {k: np.empty((rows, n_dof)) for k in runners}
    for r in range(RUNS):  # interleaved, so that drift of the machine hits all alike
        for k, run in runners.items():
            run(ns[k][r], traj[k] if r == 0 else None)
    return {k: v.ravel() for k, v in ns.items()}, traj


def pick(ns: dict[str, np.ndarray], traj: dict[str, np.ndarray], key: str) -> tuple[np.ndarray, np.ndarray]:
    return ns[key], traj[key]


def version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "?"


def main() -> None:
    demo = lab_table("T1")
    rows, n_dof = demo.shape
    step_fn = mp_step_function()

    genu, genu_fit = fit_genu(demo)
    n_basis = genu.basis_.centers.size
    mp_same, mp_same_fit = fit_mp(demo, n_basis)
    mp_default, mp_default_fit = fit_mp(demo, None)

    runners = {
        "genu": genu_runner(genu, rows - 1),
        "mp_same": mp_runner(mp_same, rows - 1, step_fn),
        "mp_default": mp_runner(mp_default, rows - 1, step_fn),
    }
    ns, traj = measure(runners, rows, n_dof)
    results = [
        Result("genu DMP.step(f_c)", n_basis, ns["genu"], traj["genu"], genu_fit),
        Result(
            "movement_primitives DMP.step(y, yd)", mp_same.n_weights_per_dim, *pick(ns, traj, "mp_same"), mp_same_fit
        ),
        Result(
            "  same, at its default n_weights_per_dim",
            mp_default.n_weights_per_dim,
            *pick(ns, traj, "mp_default"),
            mp_default_fit,
        ),
    ]

    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(
        f"DMP step, lab table T1: {rows} rows x {n_dof} DOF at dt = {DT_S} s ({(rows - 1) * DT_S:.2f} s); "
        f"{RUNS} runs x {rows - 1} steps, each step timed alone"
    )
    print(
        f"python {platform.python_version()}  numpy {np.__version__}  scipy {version('scipy')}  "
        f"movement_primitives {version('movement_primitives')} (step_function={step_fn!r})  "
        f"{platform.machine()}, CPUs {os.cpu_count()} (usable {usable})"
    )
    print()
    w = 40
    rms_title = f"{'RMS error vs demo':^27}".rstrip()
    print(f"{'':<{w}} {'weights':>7} {'timed':>6} {'median':>7} {'p99':>7} {'fit':>5} | {rms_title}")
    print(
        f"{'implementation':<{w}} {'per DOF':>7} {'steps':>6} {'[µs]':>7} {'[µs]':>7} {'[s]':>5} |"
        f" {'xm':>6} {'zm':>6} {'theta':>6} {'psi':>6}"
    )
    print(f"{'':<{w}} {'':>7} {'':>6} {'':>7} {'':>7} {'':>5} | {'[mm]':>6} {'[mm]':>6} {'[mrad]':>6} {'[mrad]':>6}")
    print("-" * (w + 65))
    rms_of: list[np.ndarray] = []
    for res in results:
        med, p99 = np.median(res.ns) / 1e3, np.percentile(res.ns, 99) / 1e3
        rms = np.sqrt(np.mean((res.traj - demo) ** 2, axis=0)) * 1e3  # m -> mm, rad -> mrad
        rms_of.append(rms)
        print(
            f"{res.name:<{w}} {res.weights:>7} {res.ns.size:>6} {med:>7.2f} {p99:>7.2f} {res.fit_s:>5.2f} |"
            + "".join(f" {v:>6.3f}" for v in rms)
        )
    print()
    g_med, m_med = np.median(results[0].ns), np.median(results[1].ns)
    g_p99, m_p99 = np.percentile(results[0].ns, 99), np.percentile(results[1].ns, 99)
    ratio = g_med / m_med
    verdict = "PASS" if ratio <= GOAL_RATIO else "MISS"
    print(f"genu / movement_primitives ({n_basis} weights/DOF both):  median {ratio:.2f}x   p99 {g_p99 / m_p99:.2f}x")
    print(
        f"goal: genu median <= {GOAL_RATIO:g}x theirs  ({g_med / 1e3:.2f} µs vs "
        f"{GOAL_RATIO * m_med / 1e3:.2f} µs)  {verdict}"
    )

    genu_res, same, default = results
    peer = f"movement_primitives DMP.step(y, yd) ({step_fn})"
    steps = f"{RUNS} runs x {rows - 1} steps each, genu at {n_basis} weights/DOF"
    for res, goal in ((same, f"median <= {GOAL_RATIO:g}x the peer's"), (default, None)):
        record(
            "bench_dmp",
            f"DMP.step over T1, the peer at {res.weights} weights/DOF",
            "us",
            np.median(genu_res.ns) / 1e3,
            np.percentile(genu_res.ns, 99) / 1e3,
            goal=goal,
            verdict=verdict if goal else None,
            peer=f"{peer}, {res.weights} weights/DOF",
            peer_median=np.median(res.ns) / 1e3,
            peer_p99=np.percentile(res.ns, 99) / 1e3,
            note=f"{steps}; fit {genu_res.fit_s:.2f} s vs {res.fit_s:.2f} s",
        )
    record(
        "bench_dmp",
        f"DMP.step genu / peer, {n_basis} weights/DOF both",
        "x",
        ratio,
        g_p99 / m_p99,
        goal=f"median <= {GOAL_RATIO:g}x",
        verdict=verdict,
    )
    peer_same = f"{peer}, {same.weights} weights/DOF"
    record("bench_dmp", "fit to T1", "s", genu_res.fit_s, peer=peer_same, peer_median=same.fit_s)
    dofs = (("xm", "mm"), ("zm", "mm"), ("theta", "mrad"), ("psi", "mrad"))
    for (dof, unit), g, m in zip(dofs, rms_of[0], rms_of[1], strict=True):
        record("bench_dmp", f"RMS error vs the demonstration, {dof}", unit, g, peer=peer_same, peer_median=m)


if __name__ == "__main__":
    main()
