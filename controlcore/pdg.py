"""PD+G joint position controller, run at the control rate (paper sec. IV and VII.A).

    tau = Kp (q_ref - q) + Kd (qd_ref - qd) + G(y)

``qd`` is the backward difference of the encoder lengths over one control period.  ``G(y)`` holds the
model's gravity with the actuators: ``J_D^T G = -W_g(y)`` (dynamics.py), evaluated at the measured pose.
Near a Type II singularity that system is ill-conditioned and G grows; saturation to ``tau_max_n``
is where the real drives end too.

Default gains hold the T2 pose against 20 N·m about psi with a deflection of about 0.07 rad: J_D's
smallest singular value there is 0.08 m/rad, so four actuators at 5e4 N/m give only ~300 N·m/rad about
the soft direction (tests/test_sim.py).  They keep the loop with the sampled derivative well damped on
the ~20 kg reflected actuator masses of the simulated robot; Kp >= 2e5 N/m goes unstable at 100 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore.dynamics import BodyParams, gravity_force_floats
from controlcore.kinematics import PAPER_GEOMETRY, Geometry, lengths_and_jacobian_floats
from controlcore.linalg4 import solve4_transposed

__all__ = ["PDGController", "PDGGains"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PDGGains:
    """Gains per actuator (q13, q23, q33, q42)."""

    kp_n_per_m: tuple[float, float, float, float] = (5.0e4, 5.0e4, 5.0e4, 5.0e4)
    kd_n_s_per_m: tuple[float, float, float, float] = (1.5e3, 1.5e3, 1.5e3, 1.5e3)
    tau_max_n: float = 1500.0
    dt_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("kp_n_per_m", "kd_n_s_per_m"):
            v = getattr(self, name)
            if len(v) != 4 or not all(math.isfinite(x) and x >= 0.0 for x in v):
                raise ValueError(f"{name} must be 4 finite non-negative gains")
        if not (self.tau_max_n > 0.0 and math.isfinite(self.tau_max_n)):
            raise ValueError("tau_max_n must be a positive force in N")
        if not (self.dt_s > 0.0 and math.isfinite(self.dt_s)):
            raise ValueError("dt_s must be a positive period in s")


class PDGController:
    """Stateful PD+G: holds the previous encoder sample for the velocity estimate."""

    def __init__(
        self,
        gains: PDGGains | None = None,
        body: BodyParams | None = None,
        geom: Geometry = PAPER_GEOMETRY,
        gravity: bool = True,
    ) -> None:
        self.gains = gains or PDGGains()
        self.body = body or BodyParams()
        self.geom = geom
        self.gravity = gravity
        self._kp = list(self.gains.kp_n_per_m)
        self._kd = list(self.gains.kd_n_s_per_m)
        self._q_prev: list[float] | None = None

    def reset(self, q_meas: ArrayLike) -> None:
        """Seed the velocity estimate from a measured q (zero velocity)."""
        self._q_prev = np.asarray(q_meas, dtype=float).tolist()

    def gravity_term(self, y: ArrayLike, jd: ArrayLike | None = None) -> Array:
        """G(y) [N]: actuator forces that balance the model's gravity at pose y (J_D at y may be given)."""
        y0, y1, y2, y3 = np.asarray(y, dtype=float).tolist()
        rows = None if jd is None else np.asarray(jd, dtype=float).tolist()
        return np.array(self._gravity_floats([y0, y1, y2, y3], rows))

    def _gravity_floats(self, y: list[float], jd_rows: list[list[float]] | None) -> list[float]:
        if jd_rows is None:
            jd_rows = lengths_and_jacobian_floats(*y, self.geom)[1]
        w0, w1, w2, w3 = gravity_force_floats(y[2], y[3], self.body)
        return solve4_transposed(jd_rows, [-w0, -w1, -w2, -w3])  # J_D^T G = -W_g

    def command(
        self, q_ref: ArrayLike, qd_ref: ArrayLike, q_meas: ArrayLike, y_meas: ArrayLike, jd: ArrayLike | None = None
    ) -> Array:
        """Actuator forces [N] for one control period, saturated to +-tau_max_n."""
        q_ref, qd_ref, q, y = (np.asarray(a, dtype=float).tolist() for a in (q_ref, qd_ref, q_meas, y_meas))
        rows = None if jd is None else np.asarray(jd, dtype=float).tolist()
        return np.array(self.command_floats(q_ref, qd_ref, q, y, rows))

    def command_floats(
        self,
        q_ref: list[float],
        qd_ref: list[float],
        q: list[float],
        y_meas: list[float],
        jd_rows: list[list[float]] | None = None,
    ) -> list[float]:
        """``command`` with the lengths, the pose and J_D's rows as plain lists (the tick's path).

        Unrolled over the 4 actuators: a fifth of the cost of the array expressions, in their order.
        """
        q_prev = q if self._q_prev is None else self._q_prev
        self._q_prev = q
        dt, lim = self.gains.dt_s, self.gains.tau_max_n
        (k0, k1, k2, k3), (c0, c1, c2, c3) = self._kp, self._kd
        r0, r1, r2, r3 = q_ref
        s0, s1, s2, s3 = qd_ref
        x0, x1, x2, x3 = q
        p0, p1, p2, p3 = q_prev
        t0 = k0 * (r0 - x0) + c0 * (s0 - (x0 - p0) / dt)
        t1 = k1 * (r1 - x1) + c1 * (s1 - (x1 - p1) / dt)
        t2 = k2 * (r2 - x2) + c2 * (s2 - (x2 - p2) / dt)
        t3 = k3 * (r3 - x3) + c3 * (s3 - (x3 - p3) / dt)
        if self.gravity:
            g0, g1, g2, g3 = self._gravity_floats(y_meas, jd_rows)
            t0, t1, t2, t3 = t0 + g0, t1 + g1, t2 + g2, t3 + g3
        return [
            -lim if t0 < -lim else lim if t0 > lim else t0,
            -lim if t1 < -lim else lim if t1 > lim else t1,
            -lim if t2 < -lim else lim if t2 > lim else t2,
            -lim if t3 < -lim else lim if t3 > lim else t3,
        ]
