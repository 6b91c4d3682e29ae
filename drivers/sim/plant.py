"""The simulated 3UPS+RPU robot: a rigid platform driven by four prismatic actuators.

Equation of motion in the pose coordinates y = (xm, zm, theta, psi):

    (M_y(y) + J_D^T M_act J_D) y'' = W_ext + W_g(y) + J_D^T tau - (D_y + J_D^T B_act J_D) y'

integrated with a fixed step of 1 ms by linearly implicit Euler: damping, brake and end-stop springs
are taken at the new velocity, so the stiff brake is stable at that step.  ``J_D`` is re-evaluated at
every step: near det J_D = 0, J_D^T tau has no component along the platform's free direction, the
actuators can no longer balance a wrench there, and the platform really drifts through the singularity.
M_y and W_g (which only rotate with theta, psi) are refreshed every ``body_update_steps`` steps.
Velocity-product terms (Coriolis, centrifugal, J_D' y') are left out: below 1 N at the < 1 rad/s
reached here, against ~100 N of gravity.

Parameters (PlantParams) and their sources:

* body: ``controlcore.dynamics.BodyParams`` defaults (10 kg, engineering estimate, see there);
* actuator reflected inertia ``M_act = J_rot (2 pi / lead)^2``: a 10 mm lead ball screw (FESTO DNCE-32-BS10
  per the paper; the NIASA M100-F16 taken alike) behind a Maxon 148867 DC motor; rotor plus screw and
  coupling taken as 5e-5 kg·m^2 (estimate) -> 19.7 kg per actuator;
* actuator viscous friction 300 N·s/m (estimate for a preloaded ball screw and its seals);
* force saturation 1500 N per actuator (order of the drives' peak thrust; estimate);
* platform damping (joint friction of the U/S joints) 5 N·s/m and 0.5 N·m·s/rad (estimate);
* end stops 10 mm beyond the lab's software range (kinematics.md sec. 10), 2e6 N/m, 2e3 N·s/m;
* brake: the actuators locked at the length they had by a 1e8 N/m, 1e5 N·s/m spring-damper
  (ball screw and brake axial stiffness, estimate; stable at any value: it is integrated implicitly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore.dynamics import BodyParams, gravity_force, mass_matrix
from controlcore.kinematics import PAPER_GEOMETRY, Geometry, lengths_and_jacobian_floats
from controlcore.linalg4 import solve_spd4

__all__ = ["Plant", "PlantParams"]

Array = NDArray[np.float64]


def _screw_inertia_kg(rotor_inertia_kg_m2: float, lead_m: float) -> float:
    return rotor_inertia_kg_m2 * (2.0 * math.pi / lead_m) ** 2


@dataclass(frozen=True)
class PlantParams:
    body: BodyParams = field(default_factory=BodyParams)
    actuator_inertia_kg: float = _screw_inertia_kg(5.0e-5, 0.010)
    actuator_friction_n_s_per_m: float = 300.0
    tau_max_n: float = 1500.0
    platform_damping: tuple[float, float, float, float] = (5.0, 5.0, 0.5, 0.5)  # N·s/m, N·s/m, N·m·s/rad x2
    end_stop_margin_m: float = 0.010
    end_stop_stiffness_n_per_m: float = 2.0e6
    end_stop_damping_n_s_per_m: float = 2.0e3
    brake_stiffness_n_per_m: float = 1.0e8
    brake_damping_n_s_per_m: float = 1.0e5
    step_s: float = 0.001
    body_update_steps: int = 10
    geom: Geometry = PAPER_GEOMETRY

    def __post_init__(self) -> None:
        for name in (
            "actuator_inertia_kg",
            "tau_max_n",
            "step_s",
            "brake_stiffness_n_per_m",
            "end_stop_stiffness_n_per_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be positive and finite")
        if self.step_s > 0.002:
            raise ValueError("step_s must be 2 ms or finer for the brake and end stops to stay stable")
        if self.body_update_steps < 1:
            raise ValueError("body_update_steps must be at least 1")


class Plant:
    """The plant's true state; only the simulated driver may read it.

    The step runs in plain floats: at 4 DOFs numpy's per-call overhead would cost more than the
    arithmetic, and the plant takes ten steps per control period.
    """

    def __init__(self, params: PlantParams, y0: ArrayLike) -> None:
        self.p = params
        self._y = [float(v) for v in np.asarray(y0, dtype=float)]
        self._v = [0.0, 0.0, 0.0, 0.0]
        self.t_s = 0.0
        self.braked = False
        self._q_lock = [0.0, 0.0, 0.0, 0.0]
        self._steps = 0
        self._q_lo = [v - params.end_stop_margin_m for v in params.geom.q_min]
        self._q_hi = [v + params.end_stop_margin_m for v in params.geom.q_max]
        self._refresh_body()
        self.end_stop = [False, False, False, False]

    @property
    def y(self) -> Array:
        """Pose [m, m, rad, rad]."""
        return np.array(self._y)

    @property
    def yd(self) -> Array:
        """Pose rates [m/s, m/s, rad/s, rad/s]."""
        return np.array(self._v)

    def _refresh_body(self) -> None:
        m_y = mass_matrix(self._y, self.p.body)
        self._m_y = m_y.tolist()
        self._m_yd = (m_y + self.p.step_s * np.diag(self.p.platform_damping)).tolist()
        self._w_g = gravity_force(self._y, self.p.body).tolist()

    def set_brake(self, on: bool) -> None:
        if on and not self.braked:
            self._q_lock = lengths_and_jacobian_floats(*self._y, self.p.geom)[0]
        self.braked = on

    def step(self, tau_n: list[float], w_ext: list[float]) -> None:
        """Advance one fixed step under actuator forces tau [N] and external generalized force W_ext."""
        p, h = self.p, self.p.step_s
        if self._steps % p.body_update_steps == 0:
            self._refresh_body()
        self._steps += 1
        y, v = self._y, self._v
        q, jd = lengths_and_jacobian_floats(y[0], y[1], y[2], y[3], p.geom)
        # Joint-space diagonal terms w (inertia + h damping + h^2 stiffness) and forces f, per actuator.
        w0 = p.actuator_inertia_kg + h * p.actuator_friction_n_s_per_m
        if self.braked:
            kb = p.brake_stiffness_n_per_m
            w = [w0 + h * p.brake_damping_n_s_per_m + h * h * kb] * 4
            f = [-kb * (q[i] - self._q_lock[i]) for i in range(4)]
        else:
            w = [w0] * 4
            f = [float(t) for t in tau_n]
        ks = p.end_stop_stiffness_n_per_m
        for i in range(4):
            over = (
                q[i] - self._q_hi[i] if q[i] > self._q_hi[i] else q[i] - self._q_lo[i] if q[i] < self._q_lo[i] else 0.0
            )
            self.end_stop[i] = over != 0.0
            if over != 0.0:
                w[i] += h * p.end_stop_damping_n_s_per_m + h * h * ks
                f[i] -= ks * over
        m_act = p.actuator_inertia_kg
        # g_i = m_act (J v)_i + h f_i: the actuators' momentum and impulse, mapped back by J^T below.
        g = [m_act * (r[0] * v[0] + r[1] * v[1] + r[2] * v[2] + r[3] * v[3]) + h * f[i] for i, r in enumerate(jd)]
        m_y, m_yd, w_g = self._m_y, self._m_yd, self._w_g
        j0, j1, j2, j3 = jd
        w0_, w1_, w2_, w3_ = w
        # lhs = M_y + h D_y + J^T diag(w) J, symmetric positive definite: the upper triangle suffices.
        lhs = [[0.0] * 4 for _ in range(4)]
        for r in range(4):
            a0, a1, a2, a3 = w0_ * j0[r], w1_ * j1[r], w2_ * j2[r], w3_ * j3[r]
            row, mrow = lhs[r], m_yd[r]
            for c in range(r, 4):
                row[c] = mrow[c] + a0 * j0[c] + a1 * j1[c] + a2 * j2[c] + a3 * j3[c]
        g0, g1, g2, g3 = g
        rhs = [
            m_y[r][0] * v[0]
            + m_y[r][1] * v[1]
            + m_y[r][2] * v[2]
            + m_y[r][3] * v[3]
            + j0[r] * g0
            + j1[r] * g1
            + j2[r] * g2
            + j3[r] * g3
            + h * (w_ext[r] + w_g[r])
            for r in range(4)
        ]
        v = solve_spd4(lhs, rhs)
        self._v = v
        self._y = [y[0] + h * v[0], y[1] + h * v[1], y[2] + h * v[2], y[3] + h * v[3]]
        self.t_s += h
