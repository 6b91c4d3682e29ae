"""Joint-space tracking of an exercise table under PD+G, with the singularity indices on every tick.

The robot is injected (any object with the ``Actuators`` and ``PoseSource`` interfaces); ``advance``
moves the world on by one period: the simulator's integrator, or a no-op on real hardware where time
passes by itself.  Indices are evaluated on the *measured* pose, as the paper does (sec. V.A).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controlcore.interfaces import Robot
from controlcore.kinematics import PoseIndices, check_pose, evaluate_pose, inverse_kinematics, limit_violations
from controlcore.kinematics import within_limits as kinematics_within_limits
from controlcore.pdg import PDGController

__all__ = ["TickRecord", "reference_lengths", "track", "validate_profile"]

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


def validate_profile(profile: Array, within_limits: bool = False) -> None:
    """Raise ValueError naming the first row (1-based) that is not an assemblable pose, or (with
    ``within_limits``) that leaves the actuator ranges or joint limits."""
    if profile.ndim != 2 or profile.shape[1] != 4 or len(profile) == 0:
        raise ValueError(f"a position profile has shape (N, 4) with N >= 1, got {profile.shape}")
    for row, y in enumerate(profile):
        try:
            check_pose(y)
        except ValueError as exc:
            raise ValueError(f"row {row + 1}: {exc}") from None
    if within_limits:
        ok = kinematics_within_limits(profile)
        if not ok.all():
            row = int(np.flatnonzero(~ok)[0])
            raise ValueError(f"row {row + 1}: {limit_violations(profile[row])[0]}")


def reference_lengths(profile: Array, dt_s: float) -> tuple[Array, Array]:
    """q_ref = IK(y_ref) per row [m] and its central-difference rate [m/s]."""
    validate_profile(profile)
    q = inverse_kinematics(profile)
    qd = np.gradient(q, dt_s, axis=0) if len(q) > 1 else np.zeros_like(q)
    return q, qd


def track(
    robot: Robot,
    advance: Callable[[float], None],
    profile: Array,
    pdg: PDGController,
    dt_s: float = 0.01,
) -> Iterator[TickRecord]:
    """Run the table row by row, one row per period; yields what each tick measured and commanded."""
    q_ref, qd_ref = reference_lengths(profile, dt_s)
    robot.enable()
    pdg.reset(robot.read_positions())
    for k in range(len(profile)):
        q = robot.read_positions()
        y = robot.read_pose().y
        tau = robot.command_force(pdg.command(q_ref[k], qd_ref[k], q, y))
        yield TickRecord(k, k * dt_s, q_ref[k], q, y, tau, evaluate_pose(y))
        advance(dt_s)
