"""Simulation speed: the simulated robot tracking the lab T1 table under PD+G, unpaced.

Run: .venv/bin/python bench/bench_sim.py
Prints the plant step, one 10 ms advance (5 plant steps of 2 ms), the PD+G command, and the T1 run through
the control loop (controlcore.tracking, with the core's watchdogs) as a multiple of real time.  Without the
evader T1 crosses the limbs 3-4 singularity, where the core's Omega_min watchdog (0.5 deg) would stop it
17 s in: for the whole table this run lowers that limit to 0.001 deg (T1 under PD+G stays above 0.1 deg).
"""

from __future__ import annotations

import time

import numpy as np
from _record import record

from controlcore.pdg import PDGController
from controlcore.safety import SafetyLimits
from controlcore.tables import lab_table
from controlcore.tracking import track
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec


def per_call_us(fn, n: int) -> tuple[float, float]:
    samples = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn()
        samples[i] = time.perf_counter_ns() - t0
    return float(np.median(samples)) / 1e3, float(np.percentile(samples, 99)) / 1e3


def main() -> None:
    profile = lab_table("T1")
    robot = SimRobot(profile[0], PatientSpec.relaxed_leg(), seed=0)
    robot.enable()
    plant = robot._plant  # the bench measures the plant itself, below the driver interface
    tau, w = [0.0] * 4, [0.0] * 4  # the plant takes plain floats, as the driver gives them
    print(f"{'benchmark':48s} {'median':>10s} {'p99':>10s}")
    med, p99 = per_call_us(lambda: plant.step(tau, w), 5000)
    print(f"{'plant step (2 ms)':48s} {med:8.1f}us {p99:8.1f}us")
    record("bench_sim", "plant step (2 ms)", "us", med, p99)
    med, p99 = per_call_us(lambda: robot.advance(0.01), 1000)
    print(f"{'SimRobot.advance(10 ms) = 5 plant steps':48s} {med:8.1f}us {p99:8.1f}us")
    record("bench_sim", "SimRobot.advance(10 ms) = 5 plant steps", "us", med, p99)
    pdg = PDGController(dt_s=0.01)
    q, y = robot.read_positions(), robot.read_pose().y
    pdg.reset(q)
    med, p99 = per_call_us(lambda: pdg.command(q, np.zeros(4), q, y), 5000)
    print(f"{'PD+G command':48s} {med:8.1f}us {p99:8.1f}us")
    record("bench_sim", "PD+G command", "us", med, p99)

    robot = SimRobot(profile[0], PatientSpec.relaxed_leg(), seed=0)
    t0 = time.perf_counter()
    limits = SafetyLimits(omega_unrecoverable_deg=0.001)
    n = len(track(robot, lambda: robot.time_s, robot.advance, profile, PDGController(dt_s=0.01), limits=limits))
    wall = time.perf_counter() - t0
    sim_s = n * 0.01
    print(f"T1 under PD+G: {n} ticks ({sim_s:.2f} s simulated) in {wall:.2f} s wall = {sim_s / wall:.1f}x real time")
    record(
        "bench_sim",
        "T1 under PD+G: speed",
        "x real time",
        sim_s / wall,
        note=f"{n} ticks ({sim_s:.2f} s simulated) in {wall:.2f} s wall",
    )


if __name__ == "__main__":
    main()
