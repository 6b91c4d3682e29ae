"""``genu demo``: a robot tracking an exercise in real time, printing live singularity indices.

The robot and its ``advance`` are injected by the caller (the CLI passes the simulator), so this
module never knows which robot it drives.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

import numpy as np
from numpy.typing import NDArray

from controlcore.interfaces import Robot
from controlcore.kinematics import inverse_kinematics
from controlcore.pdg import PDGController
from controlcore.tracking import DET_JD_LIM, OMEGA_LIM_DEG, TickRecord, track

__all__ = ["run_demo"]

PRINT_EVERY_S = 0.5


def _line(r: TickRecord, e_q_max_m: float) -> str:
    ind = r.indices
    flag = "  SINGULAR" if r.singular else ""
    y = r.y_meas
    return (
        f"t {r.t_s:6.2f} s | xm {y[0]:+.4f} zm {y[1]:.4f} m  theta {y[2]:+.4f} psi {y[3]:+.4f} rad | "
        f"Omega_min {ind.omega_min_deg:6.3f} deg ({ind.pair[0] + 1}-{ind.pair[1] + 1}) | "
        f"det J_D {ind.det_jd:+.4f} | |e_q| {e_q_max_m * 1e3:5.2f} mm | tau_max {np.abs(r.tau_n).max():6.1f} N{flag}"
    )


def run_demo(
    robot: Robot,
    advance: Callable[[float], None],
    profile: NDArray[np.float64],
    name: str,
    speed: float = 1.0,
    dt_s: float = 0.01,
    out: TextIO = sys.stdout,
) -> int:
    """Track ``profile`` with PD+G; pace at ``speed`` x real time on absolute deadlines (0 = unpaced)."""
    out.write(
        f"genu demo: {name}, {len(profile)} rows ({len(profile) * dt_s:.2f} s) at {1 / dt_s:.0f} Hz, "
        f"PD+G joint control; thresholds Omega_lim {OMEGA_LIM_DEG} deg, |J_D|_lim {DET_JD_LIM}\n"
    )
    every = round(PRINT_EVERY_S / dt_s)
    start = time.perf_counter()
    om_min, det_min, worst_e, sq = np.inf, np.inf, 0.0, 0.0
    singular_ticks = 0
    q_true_err = 0.0
    n = 0
    for r in track(robot, advance, profile, PDGController(), dt_s):
        e_q = float(np.abs(r.q_ref - r.q_meas).max())
        om_min = min(om_min, r.indices.omega_min_deg)
        det_min = min(det_min, abs(r.indices.det_jd))
        worst_e = max(worst_e, e_q)
        sq += float(np.sum((r.q_ref - r.q_meas) ** 2))
        singular_ticks += r.singular
        n += 1
        if r.k % every == 0 or r.k == len(profile) - 1:
            out.write(_line(r, e_q) + "\n")
            out.flush()
        if speed > 0.0:
            deadline = start + (r.k + 1) * dt_s / speed
            pause = deadline - time.perf_counter()
            if pause > 0.0:
                time.sleep(pause)
    q_true_err = float(np.abs(inverse_kinematics(profile[n - 1]) - robot.read_positions()).max())
    wall = time.perf_counter() - start
    out.write(
        f"done: {n} ticks in {wall:.2f} s wall | Omega_min lowest {om_min:.3f} deg | |det J_D| lowest {det_min:.4f} | "
        f"{singular_ticks * dt_s:.2f} s below a threshold | joint tracking RMS {np.sqrt(sq / (4 * n)) * 1e3:.3f} mm, "
        f"worst {worst_e * 1e3:.3f} mm, final {q_true_err * 1e3:.3f} mm\n"
    )
    return 0
