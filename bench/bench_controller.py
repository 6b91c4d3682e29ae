"""The whole 100 Hz controller.tick over the paper's T1, and the simulation speed of T1.

Run: .venv/bin/python bench/bench_controller.py

tick = indices at the measured pose + admittance + evader with its look-ahead (four candidates) + DMP
step + PD+G, timed alone on every tick of the closed-loop T1 run on the simulated robot; the evading
ticks (about 21 s of T1) are reported apart.  Goals (issue "Control laws"): tick p99 <= 150 µs;
T1 simulated at >= 50x real time (the whole experiment runner: controller, 1 kHz plant, sensors,
the FK monitor and the trace).
"""

from __future__ import annotations

import gc
import os
import time

import numpy as np
from _record import record

from controlcore.controller import Controller, ControllerConfig
from controlcore.experiment import run
from controlcore.profiles import lab_table
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec


def main() -> None:
    profile = lab_table("T1")
    robot = SimRobot(profile[0], PatientSpec(), seed=0)
    controller = Controller(profile, None, ControllerConfig())
    tick = controller.tick
    times: list[int] = []
    active: list[bool] = []

    def timed(m):
        t0 = time.perf_counter_ns()
        out = tick(m)
        times.append(time.perf_counter_ns() - t0)
        active.append(out.evader_active)
        return out

    controller.tick = timed  # type: ignore[method-assign]
    run(robot, robot.advance, controller, profile)
    t = np.array(times) / 1e3
    a = np.array(active)

    robot = SimRobot(profile[0], PatientSpec(), seed=0)
    gc.collect()
    trace = run(robot, robot.advance, Controller(profile, None, ControllerConfig()), profile)
    sim_s = len(trace.data) * 0.01

    print(f"CPUs {os.cpu_count()}, load {os.getloadavg()[0]:.2f}")
    print(f"{'controller.tick over T1':36s} {'ticks':>6s} {'median':>9s} {'p99':>9s} {'max':>9s}   goal")
    for label, sel in (("all ticks", np.ones_like(a)), ("evading ticks", a), ("other ticks", ~a)):
        x = t[sel.astype(bool)]
        print(
            f"  {label:34s} {x.size:6d} {np.median(x):7.1f}us {np.percentile(x, 99):7.1f}us {x.max():7.1f}us"
            + (
                "   p99 <= 150 us " + ("PASS" if np.percentile(x, 99) <= 150 else "MISS")
                if label == "all ticks"
                else ""
            )
        )
        has_goal = label == "all ticks"  # the goal is on every tick; the other two rows split them
        record(
            "bench_controller",
            f"controller.tick over T1, {label}",
            "us",
            np.median(x),
            np.percentile(x, 99),
            goal="p99 <= 150 us" if has_goal else None,
            verdict=("PASS" if np.percentile(x, 99) <= 150 else "MISS") if has_goal else None,
            note=f"{x.size} ticks, max {x.max():.1f} us",
        )
    factor = sim_s / trace.wall_s
    print(
        f"T1 simulated: {sim_s:.2f} s in {trace.wall_s:.2f} s wall = {factor:.1f}x real time   goal >= 50x "
        + ("PASS" if factor >= 50 else "MISS")
    )
    record(
        "bench_controller",
        "T1 simulated: speed",
        "x real time",
        factor,
        goal=">= 50x",
        verdict="PASS" if factor >= 50 else "MISS",
        note=f"{sim_s:.2f} s simulated in {trace.wall_s:.2f} s wall",
    )


if __name__ == "__main__":
    main()
