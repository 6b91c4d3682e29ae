"""``genu demo``: the combined controller (DMP + admittance + Type II evader + PD+G) running an exercise
on a robot through the control loop (controlcore.loop, simulated clock paced to real time or unpaced, the
core's watchdogs), printing the live singularity indices twice a second.

The robot, its clock and ``advance`` are injected by the caller (the CLI passes the simulator), so this
module never knows which robot it drives.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TextIO

import numpy as np
from numpy.typing import NDArray

from controlcore.approach import Approacher
from controlcore.controller import Controller, ControllerConfig, TickOutput
from controlcore.interfaces import Robot
from controlcore.loop import Loop, Record, RunState, SimClock, TickRecord, Transition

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
    now: Callable[[], float],
    advance: Callable[[float], None],
    profile: NDArray[np.float64],
    name: str,
    speed: float = 1.0,
    out: TextIO = sys.stdout,
) -> int:
    """Run ``profile`` with the paper's controller on the loop; pace at ``speed`` x real time (0 = unpaced)."""
    controller = Controller(profile)
    cfg = controller.config
    dt = cfg.dt_s
    out.write(
        f"genu demo: {name}, {len(profile)} rows ({len(profile) * dt:.2f} s) at {1 / dt:.0f} Hz; DMP + admittance + "
        f"Type II evader + PD+G; thresholds Omega_lim {cfg.evader.omega_lim_deg} deg, |J_D|_lim {cfg.evader.det_lim}\n"
    )
    every = round(PRINT_EVERY_S / dt)
    seen: dict[str, float] = {"k": 0, "om": math.inf, "det": math.inf, "dev": 0.0, "engaged": 0}
    ended: list[str] = []

    def listen(rec: Record) -> None:
        if type(rec) is Transition and rec.to == RunState.FAULTED:
            ended.append(rec.text)
        if type(rec) is not TickRecord or rec.out is None or rec.state is RunState.APPROACHING:
            return
        res, k = rec.out, int(seen["k"])
        dev = float(np.abs(rec.q - controller.q_demo[min(k, controller.rows - 1)]).max())
        seen["om"] = min(seen["om"], res.indices.omega_min_deg)
        seen["det"] = min(seen["det"], abs(res.indices.det_jd))
        seen["dev"] = max(seen["dev"], dev)
        seen["engaged"] += bool(np.abs(res.f_eva).max() > 0)
        if k % every == 0 or rec.state != RunState.RUNNING:
            out.write(_line(k * dt, rec.y, res, dev, cfg) + "\n")
            out.flush()
        seen["k"] = k + 1

    loop = Loop(
        robot, dt, SimClock(dt, speed), now=now, advance=advance, listener=listen, end_ticks=1, approach=Approacher()
    )
    robot.tare()
    start = time.perf_counter()
    for verb, arg in (("load", (controller, "demo")), ("start", None)):
        loop.apply(verb, arg)
    loop.run_session()
    wall = time.perf_counter() - start
    out.write(
        f"done: {seen['k']:.0f} ticks in {wall:.2f} s wall | Omega_min lowest {seen['om']:.3f} deg "
        f"| |det J_D| lowest {seen['det']:.4f} | evader engaged {seen['engaged'] * dt:.2f} s | largest departure "
        f"from the reference {seen['dev'] * 1e3:.2f} mm" + (f" | FAULTED: {ended[0]}" if ended else "") + "\n"
    )
    return 0
