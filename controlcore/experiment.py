"""Running the combined controller on a robot in simulated time, with a trace and the paper's metrics.

The robot and ``advance`` are injected (the CLI passes the simulator): this module never knows which
robot it drives.  Besides the controller, the runner watches the robot as an operator would: FK of the
encoders warm-started every tick, the encoder lengths against the actuator ranges, and Omega_min against
0.1 deg; any of them ends the run as diverged, with the brakes applied.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from controlcore.controller import Controller, Measurement
from controlcore.interfaces import Robot
from controlcore.kinematics import FKError, FKTracker

__all__ = ["DIVERGED_OMEGA_DEG", "TRACE_COLUMNS", "Trace", "metrics", "run", "write_outputs"]

Array = NDArray[np.float64]

DIVERGED_OMEGA_DEG = 0.1

TRACE_COLUMNS = (
    ["t_s"]
    + [f"y_ref_{c}" for c in ("xm", "zm", "theta", "psi")]
    + [f"y_{c}" for c in ("xm", "zm", "theta", "psi")]
    + [f"q_demo_{i}" for i in range(1, 5)]
    + [f"q_ref_{i}" for i in range(1, 5)]
    + [f"q_{i}" for i in range(1, 5)]
    + ["omega_min_deg", "pair_i", "pair_j", "det_jd"]
    + [f"f_eva_{i}" for i in range(1, 5)]
    + [f"f_adm_{i}" for i in range(1, 5)]
    + [f"wrench_{c}" for c in ("fx", "fy", "fz", "mx", "my", "mz")]
    + [f"patient_{c}" for c in ("xm", "zm", "theta", "psi")]
    + ["evader_active", "sing_pin"]
)


@dataclass
class Trace:
    """One row per tick, columns as TRACE_COLUMNS (units: s, m, rad, deg, N, N·m)."""

    data: Array
    diverged: bool
    reason: str | None
    wall_s: float
    direction_flips: int = 0  # the evader's direction changes within one pair (look-ahead horizon check)

    def column(self, name: str) -> Array:
        return self.data[:, TRACE_COLUMNS.index(name)]

    def columns(self, group: str) -> Array:
        """The four (or six) columns of a group: "y_ref", "y", "q_demo", "q_ref", "q", "f_eva", ..."""
        idx = [i for i, c in enumerate(TRACE_COLUMNS) if c.rsplit("_", 1)[0] == group]
        return self.data[:, idx]


def run(
    robot: Robot,
    advance: Callable[[float], None],
    controller: Controller,
    y_ref: Array,
    extra_ticks: int = 0,
    on_tick: Callable[[int, int], None] | None = None,
) -> Trace:
    """Tare, start and run ``controller`` for the profile's rows plus ``extra_ticks`` of hold."""
    dt = controller.config.dt_s
    geom = controller.config.geom
    rows = controller.rows
    ticks = rows + extra_ticks
    robot.tare()
    robot.enable()
    controller.start(robot.read_positions())
    fk = FKTracker(robot.read_pose().y, geom)  # forward_kinematics warm-started from its last pose
    q_lo, q_hi = list(geom.q_min), list(geom.q_max)
    # What each tick read and computed, made the trace's columns at the end (the arrays are the
    # tick's own: the robot's samples and the controller's outputs are new arrays every tick).
    kept: list[tuple] = []
    keep = kept.append
    reason = None
    start = time.perf_counter()
    for k in range(ticks):
        q = robot.read_positions()
        y = robot.read_pose().y
        wrench = robot.read_wrench().wrench
        out = controller.tick(Measurement(q, y, wrench))
        robot.command_force(out.tau)
        ind = out.indices
        keep(
            (
                y,
                q,
                wrench,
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
            on_tick(k, ticks)
        ql = q.tolist()
        reason = _watch(robot, q_lo, q_hi, ql, ind.omega_min_deg)
        if reason is not None:
            robot.brake()
            break
        try:
            fk.update(ql)
        except FKError as exc:
            reason = f"FK of the encoders failed: {exc}"
            robot.brake()
            break
        advance(dt)
    wall = time.perf_counter() - start
    return Trace(_trace_table(kept, dt, y_ref, controller), reason is not None, reason, wall, controller.evader.flips)


def _trace_table(kept: list[tuple], dt: float, y_ref: Array, controller: Controller) -> Array:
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
            np.asarray(y_ref, dtype=float)[row],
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


def _watch(robot: Robot, q_lo: list[float], q_hi: list[float], q: list[float], omega_min_deg: float) -> str | None:
    if omega_min_deg < DIVERGED_OMEGA_DEG:
        return f"Omega_min reached {omega_min_deg:.3f} deg"
    (q0, q1, q2, q3), (l0, l1, l2, l3), (h0, h1, h2, h3) = q, q_lo, q_hi
    if q0 < l0 or q1 < l1 or q2 < l2 or q3 < l3 or q0 > h0 or q1 > h1 or q2 > h2 or q3 > h3:
        return "an actuator left its range"
    fault = robot.fault()
    if fault is not None:
        return fault
    return None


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
    from controlcore.figures import write_figures

    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    np.savetxt(
        out_dir / "trace.csv", trace.data, delimiter=",", header=",".join(TRACE_COLUMNS), comments="", fmt="%.9g"
    )
    return [out_dir / "metrics.json", out_dir / "trace.csv", *write_figures(trace, out_dir, title, result["limbs"])]
