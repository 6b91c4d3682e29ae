"""Running a controller on a robot on the simulated clock, with a trace and the paper's metrics.

The run is controlcore.loop's, as the core's is: the same watchdogs (controlcore.safety), the same
states, the same safe stop; a watchdog's fault ends the run as diverged, with the brakes applied and the
fault's sentence as the reason.  The robot, its clock and ``advance`` are injected (the CLI and the
rehearsal worker pass the simulator): this module never knows which robot it drives.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from controlcore.approach import Approacher
from controlcore.controller import Controller
from controlcore.figures import write_figures
from controlcore.interfaces import Robot
from controlcore.loop import ApproachPlanner, Loop, Record, RunState, SimClock, TickRecord, Transition
from controlcore.safety import SafetyLimits
from controlcore.trace import TRACE_COLUMNS, Trace

__all__ = ["TRACE_COLUMNS", "Trace", "metrics", "run", "write_outputs"]

Array = NDArray[np.float64]


def run(
    robot: Robot,
    controller: Controller,
    now: Callable[[], float],
    advance: Callable[[float], None],
    on_tick: Callable[[int, int], None] | None = None,
    on_record: Callable[[Record], None] | None = None,
    limits: SafetyLimits | None = None,
    session: str = "experiment",
    approach: ApproachPlanner | None = None,
) -> Trace:
    """Tare, load, start and run ``controller`` through its profile on the simulated clock.

    The start approaches the profile's first pose as the core's does (``approach``, controlcore.approach.
    Approacher by default: nothing when the robot stands there already); the trace is the exercise's ticks.

    ``now`` is the robot's clock [s] and ``advance`` moves it on by one period; ``on_tick(k, rows)`` follows
    the progress and ``on_record`` sees every record of the loop (as the core's telemetry does).
    """
    dt = controller.config.dt_s
    rows = controller.rows
    # What each running tick read and computed, made the trace's columns at the end (the arrays are the
    # tick's own: the robot's samples and the controller's outputs are new arrays every tick).
    kept: list[tuple] = []
    keep = kept.append
    reason: list[str] = []

    def listen(rec: Record) -> None:
        if type(rec) is TickRecord:
            out = rec.out
            if out is not None and rec.state is not RunState.APPROACHING:
                ind = out.indices
                keep(
                    (
                        rec.y,
                        rec.q,
                        rec.wrench,
                        out.q_ref,
                        out.f_eva,
                        out.f_adm,
                        out.f_meas,
                        ind.omega_min_deg,
                        ind.pair,
                        ind.det_jd,
                        out.evader_active,
                        out.sing_pin,
                    )
                )
                if on_tick is not None:
                    on_tick(len(kept) - 1, rows)
        elif type(rec) is Transition and rec.to == RunState.FAULTED and rec.cause is not None:
            reason.append(rec.cause)
        if on_record is not None:
            on_record(rec)

    loop = Loop(
        robot, dt, SimClock(dt), now=now, advance=advance, limits=limits, listener=listen, end_ticks=1,
        approach=approach or Approacher(),
    )  # fmt: skip
    robot.tare()
    start = time.perf_counter()
    for verb, arg in (("load", (controller, session)), ("start", None)):
        reply = loop.apply(verb, arg)
        if not reply.ok:
            raise ValueError(f"the loop refused {verb}: {reply.reason}")
    loop.run_session()
    wall = time.perf_counter() - start
    why = reason[0] if reason else None
    return Trace(_trace_table(kept, dt, controller), why is not None, why, wall, controller.evader.flips)


def _trace_table(kept: list[tuple], dt: float, controller: Controller) -> Array:
    """The (ticks, TRACE_COLUMNS) table of what run kept per tick."""
    n = len(kept)
    if n == 0:
        return np.empty((0, len(TRACE_COLUMNS)))
    k = np.arange(n)
    row = np.minimum(k, controller.rows - 1)
    y, q, wrench, q_ref, f_eva, f_adm, f_meas, omega, pair, det, active, pin = zip(*kept, strict=True)
    pairs = np.array(pair, dtype=float) + 1.0
    data = np.column_stack(
        (
            k * dt,
            controller.y_demo[row],
            np.array(y, dtype=float),
            controller.q_demo[row],
            np.array(q_ref, dtype=float),
            np.array(q, dtype=float),
            np.array(omega, dtype=float),
            pairs,
            np.array(det, dtype=float),
            np.array(f_eva, dtype=float),
            np.array(f_adm, dtype=float),
            np.array(wrench, dtype=float),
            -np.array(f_meas, dtype=float),
            np.array(active, dtype=float),
            np.array(pin, dtype=float),
        )
    )
    assert data.shape == (n, len(TRACE_COLUMNS))
    return data


def _longest_window(flags: Array) -> tuple[int, int] | None:
    best, start = None, None
    for i, f in enumerate(np.append(flags, 0.0)):
        if f and start is None:
            start = i
        elif not f and start is not None:
            if best is None or i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    return best


def metrics(trace: Trace, dt_s: float = 0.01) -> dict:
    """The figures the paper's section VII reports, computed from a trace."""
    d = trace.data
    om = trace.column("omega_min_deg")
    # Engaged: below a threshold, or still pushing with its integrators after exit (eq. 25), as in Fig. 8.
    active = (trace.column("evader_active") > 0.5) | (np.abs(trace.columns("f_eva")).max(axis=1) > 1e-9)
    win = _longest_window(active)
    pair_i, pair_j = trace.column("pair_i"), trace.column("pair_j")
    limbs = directions = None
    om_charged = None
    if win is not None:
        sl = slice(*win)
        pairs, counts = np.unique(np.column_stack((pair_i[sl], pair_j[sl])), axis=0, return_counts=True)
        limbs = [int(v) for v in pairs[np.argmax(counts)]]
        f_eva = trace.columns("f_eva")[win[1] - 1]
        directions = [int(np.sign(f_eva[limb - 1])) for limb in limbs]
        # "after the integrator has charged": from when the pair's force first reaches 90 % of its peak
        force = np.abs(trace.columns("f_eva")[sl][:, limbs[0] - 1])
        charged = int(np.argmax(force >= 0.9 * force.max()))
        om_charged = float(np.nanmin(om[win[0] + charged : win[1]]))
    q, q_demo = trace.columns("q"), trace.columns("q_demo")
    y, y_ref = trace.columns("y"), trace.columns("y_ref")
    torque_psi = trace.column("patient_psi")
    return {
        "omega_min_deg_min": float(np.nanmin(om)),
        "omega_min_deg_final": float(om[-1]),
        "omega_min_deg_after_charge": om_charged,
        "evader_active_s": None if win is None else [win[0] * dt_s, win[1] * dt_s],
        "evader_active_total_s": float(active.sum() * dt_s),
        "limbs": limbs,
        "directions": directions,
        "direction_flips": trace.direction_flips,
        "delta_q_max_m": np.abs(q - q_demo).max(axis=0).tolist(),
        "det_jd_min": float(np.nanmin(np.abs(trace.column("det_jd")))),
        "diverged": trace.diverged,
        "diverged_reason": trace.reason,
        "max_torque_psi_Nm": float(np.nanmax(torque_psi)),
        "psi_max_rad": float(np.nanmax(y[:, 3])),
        "tracking_rmse": np.sqrt(np.nanmean((y - y_ref) ** 2, axis=0)).tolist(),
        "ticks": len(d),
        "wall_s": trace.wall_s,
        "realtime_factor": float(len(d) * dt_s / trace.wall_s) if trace.wall_s > 0 else math.inf,
    }


def write_outputs(trace: Trace, result: dict, out_dir: Path, title: str) -> list[Path]:
    """DIR/metrics.json, DIR/trace.csv (one row per tick, TRACE_COLUMNS) and the figures."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    np.savetxt(
        out_dir / "trace.csv", trace.data, delimiter=",", header=",".join(TRACE_COLUMNS), comments="", fmt="%.9g"
    )
    return [out_dir / "metrics.json", out_dir / "trace.csv", *write_figures(trace, out_dir, title, result["limbs"])]
