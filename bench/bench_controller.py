"""The whole 100 Hz controller.tick over the paper's T1, and the simulation speed of T1.

Run: .venv/bin/python bench/bench_controller.py

tick = indices at the measured pose + admittance + evader with its look-ahead (four candidates) + DMP
step + PD+G, timed alone on every tick of the closed-loop T1 run on the simulated robot; the evading
ticks (about 21 s of T1) are reported apart.  Goals (issue "Control laws"): tick p99 <= 150 µs;
T1 simulated at >= 50x real time (the whole experiment runner: controller, plant at 2 ms steps, sensors,
the FK monitor and the trace).

The run is set up as ``genu core`` sets up its control thread (FIFO priority when the OS grants it, the
start-up heap frozen out of the GC), and each tick is also timed on the thread's CPU clock: on a shared
machine the wall time includes time descheduled for other processes, which the CPU time leaves out.

Baseline, in the same run: the same benchmark of another commit (``--baseline``, default the last commit
with the hand-unrolled Python float layer), exported with ``git archive``, its kernels compiled with this
interpreter's compiler, run first in a subprocess on this venv; ``--baseline none`` skips it.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import shlex
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

import numpy as np
from _record import record

from controlcore.controller import Controller, ControllerConfig
from controlcore.experiment import run
from controlcore.service import REALTIME_PRIORITY
from controlcore.tables import lab_table
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec


def realtime_like_the_core() -> bool:
    """The control thread's set-up in ``genu core`` (controlcore.service): FIFO priority when the OS grants
    it, the start-up heap frozen out of the garbage collector."""
    gc.collect()
    gc.freeze()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))
        return True
    except (AttributeError, OSError):
        return False


REPO = Path(__file__).resolve().parent.parent
# the last commit of the three forms of the math (numpy, hand-unrolled Python floats, C kernels)
BASELINE = "0e725e8"
# set for the baseline's own run, so a baseline that has this option does not start one of its own
NO_BASELINE_ENV = "GENU_BENCH_NO_BASELINE"
FIGURES = {
    "controller.tick over T1, all ticks": "all ticks",
    "controller.tick over T1, evading ticks": "evading ticks",
    "controller.tick over T1, other ticks": "other ticks",
    "controller.tick over T1, thread CPU time": "all ticks, thread CPU time",
    "T1 simulated: speed": "speed",
}


def baseline_figures(rev: str) -> dict[str, tuple[float, float | None]]:
    """{row: (median or value, p99)} of this benchmark at commit ``rev``, run in a subprocess."""
    with tempfile.TemporaryDirectory(prefix="genu-bench-baseline-") as tmp:
        archive = subprocess.run(["git", "-C", str(REPO), "archive", rev], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        cc = shlex.split(sysconfig.get_config_var("CC") or "cc")
        so = Path(tmp, "controlcore", "_kernels" + sysconfig.get_config_var("EXT_SUFFIX"))
        include = sysconfig.get_paths()["include"]
        src = Path(tmp, "controlcore", "_kernels.c")
        subprocess.run(
            [*cc, "-O2", "-ffp-contract=off", "-shared", "-fPIC", "-I", include, str(src), "-o", str(so)], check=True
        )
        out = Path(tmp, "figures.jsonl")
        env = dict(os.environ, PYTHONPATH=tmp, GENU_BENCH_JSON=str(out), **{NO_BASELINE_ENV: "1"})
        subprocess.run(
            [sys.executable, str(Path(tmp, "bench", "bench_controller.py"))], cwd=tmp, env=env, check=True,
            stdout=subprocess.DEVNULL,
        )  # fmt: skip
        figures = {}
        for line in out.read_text().splitlines():
            f = json.loads(line)
            if f["bench"] == "bench_controller" and f["figure"] in FIGURES:
                figures[FIGURES[f["figure"]]] = (f["median"], f["p99"])
        return figures


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default=BASELINE, help="commit to run beside this tree, or 'none'")
    args = ap.parse_args()
    rev = None if args.baseline == "none" or os.environ.get(NO_BASELINE_ENV) else args.baseline
    base: dict[str, tuple[float, float | None]] = {}
    if rev:
        try:
            base = baseline_figures(rev)
        except (OSError, subprocess.CalledProcessError) as exc:  # no git, no compiler, or the commit is not here
            print(f"baseline {rev} not run: {exc}")
            rev = None
    peer = f"commit {rev}" if rev else None
    profile = lab_table("T1")
    fifo = realtime_like_the_core()
    robot = SimRobot(profile[0], PatientSpec(), seed=0)
    controller = Controller(profile, None, ControllerConfig())
    tick = controller.tick
    times: list[int] = []
    cpu: list[int] = []
    active: list[bool] = []
    clock, thread_clock = time.perf_counter_ns, time.thread_time_ns

    def timed(m, rate=1.0):
        c0, t0 = thread_clock(), clock()
        out = tick(m, rate)
        t1, c1 = clock(), thread_clock()
        times.append(t1 - t0)
        cpu.append(c1 - c0)
        active.append(out.evader_active)
        return out

    controller.tick = timed  # type: ignore[method-assign]
    run(robot, controller, lambda: robot.time_s, robot.advance)
    t = np.array(times) / 1e3
    c = np.array(cpu) / 1e3
    a = np.array(active)

    robot = SimRobot(profile[0], PatientSpec(), seed=0)
    gc.collect()
    trace = run(robot, Controller(profile, None, ControllerConfig()), lambda: robot.time_s, robot.advance)
    sim_s = len(trace.data) * 0.01

    def beside(row: str, p99: bool = True) -> str:
        if row not in base:
            return ""
        m, q = base[row]
        return f"   {rev}: median {m:.1f}us p99 {q:.1f}us" if p99 else f"   {rev}: {m:.1f}x"

    print(f"CPUs {os.cpu_count()}, load {os.getloadavg()[0]:.2f}, FIFO priority {'on' if fifo else 'refused'}")
    print(f"{'controller.tick over T1':36s} {'ticks':>6s} {'median':>9s} {'p99':>9s} {'max':>9s}   goal")
    for label, sel in (("all ticks", np.ones_like(a)), ("evading ticks", a), ("other ticks", ~a)):
        x = t[sel.astype(bool)]
        has_goal = label == "all ticks"  # the goal is on every tick; the other two rows split them
        verdict = "PASS" if np.percentile(x, 99) <= 150 else "MISS"
        print(
            f"  {label:34s} {x.size:6d} {np.median(x):7.1f}us {np.percentile(x, 99):7.1f}us {x.max():7.1f}us"
            + (f"   p99 <= 150 us {verdict}" if has_goal else "")
            + beside(label)
        )
        record(
            "bench_controller",
            f"controller.tick over T1, {label}",
            "us",
            np.median(x),
            np.percentile(x, 99),
            goal="p99 <= 150 us" if has_goal else None,
            verdict=verdict if has_goal else None,
            peer=peer if label in base else None,
            peer_median=base.get(label, (None, None))[0],
            peer_p99=base.get(label, (None, None))[1],
            note=f"{x.size} ticks, max {x.max():.1f} us",
        )
    # the thread's CPU time leaves out the time the tick spent descheduled: on a shared machine that is the
    # other processes' load, which the robot's PC (the core alone on an isolated CPU) does not have
    p99_cpu = np.percentile(c, 99)
    label = "all ticks, thread CPU time"
    print(
        f"  {label:34s} {c.size:6d} {np.median(c):7.1f}us {p99_cpu:7.1f}us {c.max():7.1f}us"
        f"   p99 <= 150 us {'PASS' if p99_cpu <= 150 else 'MISS'}" + beside(label)
    )
    record(
        "bench_controller",
        "controller.tick over T1, thread CPU time",
        "us",
        np.median(c),
        p99_cpu,
        goal="p99 <= 150 us",
        verdict="PASS" if p99_cpu <= 150 else "MISS",
        peer=peer if label in base else None,
        peer_median=base.get(label, (None, None))[0],
        peer_p99=base.get(label, (None, None))[1],
        note="excludes time descheduled by other processes",
    )
    factor = sim_s / trace.wall_s
    print(
        f"T1 simulated: {sim_s:.2f} s in {trace.wall_s:.2f} s wall = {factor:.1f}x real time   goal >= 50x "
        + ("PASS" if factor >= 50 else "MISS")
        + beside("speed", p99=False)
    )
    record(
        "bench_controller",
        "T1 simulated: speed",
        "x real time",
        factor,
        goal=">= 50x",
        verdict="PASS" if factor >= 50 else "MISS",
        peer=peer if "speed" in base else None,
        peer_median=base.get("speed", (None, None))[0],
        note=f"{sim_s:.2f} s simulated in {trace.wall_s:.2f} s wall",
    )


if __name__ == "__main__":
    main()
