"""Joint-space tracking of an exercise table under PD+G alone, with the singularity indices on every tick.

``ProfileTracker`` is the controller (no DMP, no couplings: the table's lengths row by row); ``track`` runs
it through the control loop (controlcore.loop) on the simulated clock, with the core's watchdogs.  The robot
is injected (any object with the ``Robot`` interfaces); ``advance`` moves the world on by one period.
Indices are evaluated on the *measured* pose, as the paper does (sec. V.A).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controlcore.controller import Measurement, TickOutput
from controlcore.interfaces import Robot
from controlcore.kinematics import PoseIndices, evaluate_pose
from controlcore.loop import Loop, Record, SimClock
from controlcore.loop import TickRecord as LoopRecord
from controlcore.pdg import PDGController
from controlcore.profiles import reference_lengths
from controlcore.safety import SafetyLimits

__all__ = ["ProfileTracker", "TickRecord", "track"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TickRecord:
    k: int
    t_s: float
    q_ref: Array
    q_meas: Array
    y_meas: Array
    tau_n: Array
    indices: PoseIndices


class ProfileTracker:
    """PD+G on IK(y_ref) of the table, one row per period (``rate`` < 1 slows the rows, hold keeps the row)."""

    def __init__(self, profile: Array, pdg: PDGController) -> None:
        self.y_demo = np.asarray(profile, dtype=float)
        self.q_demo, self._qd = reference_lengths(self.y_demo, pdg.dt_s)
        self.rows = len(self.q_demo)
        self.pdg = pdg
        self.dt_s = pdg.dt_s
        self._at = 0.0

    @property
    def row(self) -> int:
        return min(int(self._at), self.rows - 1)

    @property
    def finished(self) -> bool:
        return self._at >= self.rows - 1

    @property
    def progress(self) -> float:
        return min(1.0, self._at / max(1, self.rows - 1))

    @property
    def y_ref(self) -> Array:
        return self.y_demo[self.row]

    @property
    def tau_max_n(self) -> float:
        return self.pdg.gains.tau_max_n

    def start(self, q_meas: Array) -> None:
        self.pdg.reset(q_meas)
        self._at = 0.0

    def follow(self, m: Measurement, q_ref: Array, qd_ref: Array) -> TickOutput:
        """PD+G on a given joint reference (the loop's approach)."""
        ind = evaluate_pose(m.y)
        tau = self.pdg.command(q_ref, qd_ref, m.q, m.y, ind.jd)
        zero = np.zeros(4)
        return TickOutput(tau, q_ref, qd_ref, ind, zero, zero, zero, zero, False, False, 1.0, 0.0)

    def update(
        self, m: Measurement, dt: float, rate: float = 1.0, *, hold: bool = False, stopping: bool = False
    ) -> TickOutput:
        k = self.row
        zero = np.zeros(4)
        qd_ref = zero if hold else self._qd[k] * rate
        ind = evaluate_pose(m.y)
        tau = self.pdg.command(self.q_demo[k], qd_ref, m.q, m.y, ind.jd)
        if not hold:
            self._at += rate
        return TickOutput(tau, self.q_demo[k], qd_ref, ind, zero, zero, zero, zero, False, False, 1.0, self.progress)


def track(
    robot: Robot,
    now: Callable[[], float],
    advance: Callable[[float], None],
    profile: Array,
    pdg: PDGController,
    limits: SafetyLimits | None = None,
) -> list[TickRecord]:
    """Run the table row by row, one row per period (the PD+G's dt_s), until its end or a watchdog's
    fault; what each tick measured and commanded."""
    tracker = ProfileTracker(profile, pdg)
    dt_s = pdg.dt_s
    records: list[TickRecord] = []

    def listen(rec: Record) -> None:
        if type(rec) is LoopRecord and rec.out is not None:
            k, out = len(records), rec.out
            records.append(TickRecord(k, k * dt_s, out.q_ref, rec.q, rec.y, out.tau, out.indices))

    loop = Loop(robot, dt_s, SimClock(dt_s), now=now, advance=advance, limits=limits, listener=listen, end_ticks=1)
    for verb, arg in (("load", (tracker, "tracking")), ("start", None)):
        reply = loop.apply(verb, arg)
        if not reply.ok:
            raise ValueError(f"the loop refused {verb}: {reply.reason}")
    loop.run_session()
    return records
