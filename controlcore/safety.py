"""Watchdogs of the control core, checked on every tick while a session moves the robot.

Each check names its cause in one sentence; the loop (controlcore.loop) answers any of them with a
controlled stop (actuators braked at their current lengths: zero velocity) and a fault record, whether it
runs the core on real time or a rehearsal on the simulated clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controlcore.interfaces import PoseSample, WrenchSample
from controlcore.kinematics import PAPER_GEOMETRY, FKError, FKTracker, Geometry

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
    """Stateful checks: the FK warm start and how long each slow condition has lasted.

    One call per tick of a moving session, so it works on plain floats (a numpy call on 4 floats costs
    several times its arithmetic) and keeps the encoders' FK warm-started (kinematics.FKTracker).
    """

    def __init__(self, limits: SafetyLimits, tau_max_n: float, geom: Geometry = PAPER_GEOMETRY) -> None:
        self.limits = limits
        self.tau_max_n = tau_max_n
        self.geom = geom
        self._q_lo = list(geom.q_min)
        self._q_hi = list(geom.q_max)
        self._range = list(limits.wrench_range)
        self.reset(None, 0.0)

    def reset(self, y: Array | None, now_s: float) -> None:
        """A new session from pose ``y`` (None: from the first pose checked) at ``now_s``."""
        self._fk: FKTracker | None = None if y is None else FKTracker(y, self.geom)
        self._low_since: float | None = None
        self._sat_since: float | None = None
        self._start = now_s

    def check(
        self, now_s: float, q: Array, pose: PoseSample, wrench: WrenchSample, tau: Array | None, omega_min_deg: float
    ) -> str | None:
        """The first failed check, as a sentence, or None."""
        lim = self.limits
        isfinite = math.isfinite
        if now_s - pose.t_s > lim.stale_s:
            return f"stale pose: no motion-capture sample for {1e3 * (now_s - pose.t_s):.0f} ms"
        if now_s - wrench.t_s > lim.stale_s:
            return f"stale wrench: no force/torque sample for {1e3 * (now_s - wrench.t_s):.0f} ms"
        # the fast path unrolled over the 4 (6) channels; the message is built only on a failure
        y = pose.y.tolist()
        y0, y1, y2, y3 = y
        if not (pose.valid and isfinite(y0) and isfinite(y1) and isfinite(y2) and isfinite(y3)):
            return "invalid pose: the motion capture lost the platform"
        ql = q.tolist()
        q0, q1, q2, q3 = ql
        if not (isfinite(q0) and isfinite(q1) and isfinite(q2) and isfinite(q3)):
            return "invalid encoder reading (not a number)"
        w = wrench.wrench.tolist()
        w0, w1, w2, w3, w4, w5 = w
        r0, r1, r2, r3, r4, r5 = self._range
        if not (
            abs(w0) <= r0 and abs(w1) <= r1 and abs(w2) <= r2 and abs(w3) <= r3 and abs(w4) <= r4 and abs(w5) <= r5
        ):
            if not all(map(isfinite, w)):  # NaN fails every comparison
                return "invalid force/torque reading (not a number)"
            i = next(i for i in range(6) if abs(w[i]) > self._range[i])
            return (
                f"force/torque reading {('Fx', 'Fy', 'Fz', 'Mx', 'My', 'Mz')[i]} = {w[i]:.1f} beyond the sensor's range"
            )
        (l0, l1, l2, l3), (h0, h1, h2, h3) = self._q_lo, self._q_hi
        if not (l0 <= q0 <= h0 and l1 <= q1 <= h1 and l2 <= q2 <= h2 and l3 <= q3 <= h3):
            i = next(i for i in range(4) if not self._q_lo[i] <= ql[i] <= self._q_hi[i])
            return f"actuator {i + 1} beyond its range: q = {ql[i]:.4f} m"
        try:
            if self._fk is None:
                self._fk = FKTracker(y, self.geom)
            self._fk.update(ql)
        except FKError as exc:
            return f"forward kinematics of the encoders failed: {exc}"
        if omega_min_deg < lim.omega_unrecoverable_deg:
            self._low_since = now_s if self._low_since is None else self._low_since
            if now_s - self._low_since >= lim.omega_unrecoverable_s - 1e-9:
                return f"Omega_min {omega_min_deg:.2f} deg below {lim.omega_unrecoverable_deg} deg: not recovering"
        else:
            self._low_since = None
        t = None if tau is None else tau.tolist()
        if t is not None and max(abs(t[0]), abs(t[1]), abs(t[2]), abs(t[3])) >= self.tau_max_n:
            self._sat_since = now_s if self._sat_since is None else self._sat_since
            if now_s - self._sat_since >= lim.saturation_s - 1e-9:
                i = max(range(4), key=lambda k: abs(t[k]))
                return f"actuator {i + 1} saturated at {t[i]:+.0f} N"
        else:
            self._sat_since = None
        return None
