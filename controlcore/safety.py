"""Watchdogs of the control core, checked on every tick while a session moves the robot.

Each check names its cause in one sentence; the service answers any of them with a controlled stop
(actuators braked at their current lengths: zero velocity) and a fault event.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controlcore.interfaces import PoseSample, WrenchSample
from controlcore.kinematics import PAPER_GEOMETRY, FKError, Geometry, forward_kinematics

__all__ = ["SafetyLimits", "Watchdog"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SafetyLimits:
    stale_s: float = 0.05  # no new pose or wrench sample for this long [s]
    omega_unrecoverable_deg: float = 0.5  # Omega_min below this ...
    omega_unrecoverable_s: float = 0.1  # ... for this long [s]: the evader cannot recover
    saturation_s: float = 0.05  # an actuator at its force limit for this long [s]
    # The FTN-Delta's ranges (paper sec. VII.A.3): Fx, Fy, Fz [N], Mx, My, Mz [N·m]
    wrench_range: tuple[float, ...] = (330.0, 330.0, 990.0, 30.0, 30.0, 30.0)

    def __post_init__(self) -> None:
        for name in ("stale_s", "omega_unrecoverable_deg", "omega_unrecoverable_s", "saturation_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"safety limit {name} must be positive and finite")
        if len(self.wrench_range) != 6 or not all(r > 0.0 for r in self.wrench_range):
            raise ValueError("wrench_range must be 6 positive ranges")


class Watchdog:
    """Stateful checks: the FK warm start and how long each slow condition has lasted."""

    def __init__(self, limits: SafetyLimits, tau_max_n: float, geom: Geometry = PAPER_GEOMETRY) -> None:
        self.limits = limits
        self.tau_max_n = tau_max_n
        self.geom = geom
        self._q_lo = np.array(geom.q_min)
        self._q_hi = np.array(geom.q_max)
        self._range = np.array(limits.wrench_range)
        self.reset(None, 0.0)

    def reset(self, y: Array | None, now_s: float) -> None:
        self._y_fk = None if y is None else np.array(y, dtype=float)
        self._low_since: float | None = None
        self._sat_since: float | None = None
        self._start = now_s

    def check(
        self, now_s: float, q: Array, pose: PoseSample, wrench: WrenchSample, tau: Array | None, omega_min_deg: float
    ) -> str | None:
        """The first failed check, as a sentence, or None."""
        lim = self.limits
        if now_s - pose.t_s > lim.stale_s:
            return f"stale pose: no motion-capture sample for {1e3 * (now_s - pose.t_s):.0f} ms"
        if now_s - wrench.t_s > lim.stale_s:
            return f"stale wrench: no force/torque sample for {1e3 * (now_s - wrench.t_s):.0f} ms"
        if not pose.valid or not np.all(np.isfinite(pose.y)):
            return "invalid pose: the motion capture lost the platform"
        if not np.all(np.isfinite(q)):
            return "invalid encoder reading (not a number)"
        if not np.all(np.isfinite(wrench.wrench)):
            return "invalid force/torque reading (not a number)"
        over = np.flatnonzero(np.abs(wrench.wrench) > self._range)
        if over.size:
            axis = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")[int(over[0])]
            return f"force/torque reading {axis} = {wrench.wrench[over[0]]:.1f} beyond the sensor's range"
        out = np.flatnonzero((q < self._q_lo) | (q > self._q_hi))
        if out.size:
            i = int(out[0])
            return f"actuator {i + 1} beyond its range: q = {q[i]:.4f} m"
        try:
            self._y_fk = forward_kinematics(q, pose.y if self._y_fk is None else self._y_fk, self.geom).y
        except FKError as exc:
            return f"forward kinematics of the encoders failed: {exc}"
        if omega_min_deg < lim.omega_unrecoverable_deg:
            self._low_since = now_s if self._low_since is None else self._low_since
            if now_s - self._low_since >= lim.omega_unrecoverable_s - 1e-9:
                return f"Omega_min {omega_min_deg:.2f} deg below {lim.omega_unrecoverable_deg} deg: not recovering"
        else:
            self._low_since = None
        if tau is not None and np.any(np.abs(tau) >= self.tau_max_n):
            self._sat_since = now_s if self._sat_since is None else self._sat_since
            if now_s - self._sat_since >= lim.saturation_s - 1e-9:
                i = int(np.argmax(np.abs(tau)))
                return f"actuator {i + 1} saturated at {tau[i]:+.0f} N"
        else:
            self._sat_since = None
        return None
