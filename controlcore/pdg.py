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
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore import _kernels
from controlcore.dynamics import BodyParams, gravity_force
from controlcore.kinematics import PAPER_GEOMETRY, Geometry, jacobian

__all__ = ["PDGController", "PDGGains"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PDGGains:
    """Gains per actuator (q13, q23, q33, q42)."""

    kp_n_per_m: tuple[float, float, float, float] = (5.0e4, 5.0e4, 5.0e4, 5.0e4)
    kd_n_s_per_m: tuple[float, float, float, float] = (1.5e3, 1.5e3, 1.5e3, 1.5e3)
    tau_max_n: float = 1500.0

    def __post_init__(self) -> None:
        for name in ("kp_n_per_m", "kd_n_s_per_m"):
            v = getattr(self, name)
            if len(v) != 4 or not all(math.isfinite(x) and x >= 0.0 for x in v):
                raise ValueError(f"{name} must be 4 finite non-negative gains")
        if not (self.tau_max_n > 0.0 and math.isfinite(self.tau_max_n)):
            raise ValueError("tau_max_n must be a positive force in N")


class PDGController:
    """Stateful PD+G: holds the previous encoder sample for the velocity estimate.

    ``dt_s`` is the control period the velocity estimate divides by: the caller's (ControllerConfig.dt_s
    for the combined controller), never a gain.

    ``command`` runs compiled (``_kernels.pdg``); ``gravity_term`` is its gravity balance in numpy, the
    reference the tests hold it to.
    """

    def __init__(
        self,
        gains: PDGGains | None = None,
        body: BodyParams | None = None,
        geom: Geometry = PAPER_GEOMETRY,
        gravity: bool = True,
        *,
        dt_s: float,
    ) -> None:
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError("dt_s must be a positive period in s")
        self.gains = g = gains or PDGGains()
        self.dt_s = dt_s
        self.body = body or BodyParams()
        self.geom = geom
        self.gravity = gravity
        self._gains = (*map(float, g.kp_n_per_m), *map(float, g.kd_n_s_per_m), float(dt_s), float(g.tau_max_n))
        self._body = self.body._scalars if gravity else None
        self._q_prev: Sequence[float] | Array | None = None

    def reset(self, q_meas: ArrayLike) -> None:
        """Seed the velocity estimate from a measured q (zero velocity)."""
        self._q_prev = np.asarray(q_meas, dtype=float).tolist()

    def gravity_term(self, y: ArrayLike, jd: ArrayLike | None = None) -> Array:
        """G(y) [N]: actuator forces that balance the model's gravity at pose y (J_D at y may be given)."""
        j = jacobian(y, self.geom) if jd is None else np.asarray(jd, dtype=float)
        return np.linalg.solve(j.T, -gravity_force(y, self.body))  # J_D^T G = -W_g

    def command(
        self,
        q_ref: Sequence[float] | Array,
        qd_ref: Sequence[float] | Array,
        q_meas: Sequence[float] | Array,
        y_meas: Sequence[float] | Array,
        jd: Sequence[Sequence[float]] | Array | None = None,
    ) -> Array:
        """Actuator forces [N] for one control period, saturated to +-tau_max_n.

        Lists are the fast arguments (arrays work too); ``jd`` is J_D at ``y_meas`` if the caller has it.
        """
        q_prev = q_meas if self._q_prev is None else self._q_prev
        self._q_prev = q_meas
        theta, psi = float(y_meas[2]), float(y_meas[3])
        if jd is None and self._body is not None:
            jd = _kernels.ik_jd(*map(float, y_meas), self.geom._scalars)[1]
        return np.array(_kernels.pdg(q_ref, qd_ref, q_meas, q_prev, self._gains, jd, theta, psi, self._body))
