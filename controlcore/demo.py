"""``genu demo``: the combined controller (DMP + admittance + Type II evader + PD+G) running an exercise
on a robot in real time, printing the live singularity indices twice a second.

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

from controlcore.controller import Controller, ControllerConfig, Measurement, TickOutput
from controlcore.interfaces import Robot

__all__ = ["run_demo"]

PRINT_EVERY_S = 0.5


def _line(t_s: float, y: NDArray[np.float64], out: TickOutput, dev_m: float, cfg: ControllerConfig) -> str:
    ind = out.indices
    singular = ind.omega_min_deg < cfg.evader.omega_lim_deg or abs(ind.det_jd) < cfg.evader.det_lim
    evader = f"evader {np.abs(out.f_eva).max():5.2f} N" if np.abs(out.f_eva).max() > 0 else "evader   off  "
    return (
        f"t {t_s:6.2f} s | xm {y[0]:+.4f} zm {y[1]:.4f} m  theta {y[2]:+.4f} psi {y[3]:+.4f} rad | "
        f"Omega_min {ind.omega_min_deg:6.3f} deg ({ind.pair[0] + 1}-{ind.pair[1] + 1}) | "
        f"det J_D {ind.det_jd:+.4f} | {evader} | off the reference {dev_m * 1e3:5.2f} mm"
        + ("  SINGULAR" if singular else "")
    )


def run_demo(
    robot: Robot,
    advance: Callable[[float], None],
    profile: NDArray[np.float64],
    name: str,
    speed: float = 1.0,
    out: TextIO = sys.stdout,
) -> int:
    """Run ``profile`` with the paper's controller; pace at ``speed`` x real time (0 = unpaced)."""
    controller = Controller(profile)
    cfg = controller.config
    dt = cfg.dt_s
    out.write(
        f"genu demo: {name}, {len(profile)} rows ({len(profile) * dt:.2f} s) at {1 / dt:.0f} Hz; DMP + admittance + "
        f"Type II evader + PD+G; thresholds Omega_lim {cfg.evader.omega_lim_deg} deg, |J_D|_lim {cfg.evader.det_lim}\n"
    )
    every = round(PRINT_EVERY_S / dt)
    robot.tare()
    robot.enable()
    controller.start(robot.read_positions())
    start = time.perf_counter()
    om_low, det_low, dev_max = np.inf, np.inf, 0.0
    engaged = 0
    for k in range(controller.rows):
        q = robot.read_positions()
        y = robot.read_pose().y
        res = controller.tick(Measurement(q, y, robot.read_wrench().wrench))
        robot.command_force(res.tau)
        dev = float(np.abs(q - controller.q_demo[k]).max())
        om_low = min(om_low, res.indices.omega_min_deg)
        det_low = min(det_low, abs(res.indices.det_jd))
        dev_max = max(dev_max, dev)
        engaged += bool(np.abs(res.f_eva).max() > 0)
        if k % every == 0 or k == controller.rows - 1:
            out.write(_line(k * dt, y, res, dev, cfg) + "\n")
            out.flush()
        advance(dt)
        if speed > 0.0:
            pause = start + (k + 1) * dt / speed - time.perf_counter()
            if pause > 0.0:
                time.sleep(pause)
    robot.brake()
    wall = time.perf_counter() - start
    out.write(
        f"done: {controller.rows} ticks in {wall:.2f} s wall | Omega_min lowest {om_low:.3f} deg "
        f"| |det J_D| lowest {det_low:.4f} | evader engaged {engaged * dt:.2f} s | largest departure from the "
        f"reference {dev_max * 1e3:.2f} mm\n"
    )
    return 0
