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
from controlcore.kinematics import PAPER_GEOMETRY, Geometry, lengths_and_jacobian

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
    """The plant's true state; only the simulated driver may read it."""

    def __init__(self, params: PlantParams, y0: ArrayLike) -> None:
        self.p = params
        self.y = np.array(y0, dtype=float)
        self.yd = np.zeros(4)
        self.t_s = 0.0
        self.braked = False
        self._q_lock = np.zeros(4)
        self._steps = 0
        self._m_act = np.full(4, params.actuator_inertia_kg)
        self._q_lo = np.array(params.geom.q_min) - params.end_stop_margin_m
        self._q_hi = np.array(params.geom.q_max) + params.end_stop_margin_m
        self._d_y = np.diag(params.platform_damping)
        self._refresh_body()
        self.end_stop = np.zeros(4, dtype=bool)

    def _refresh_body(self) -> None:
        self._m_y = mass_matrix(self.y, self.p.body)
        self._w_g = gravity_force(self.y, self.p.body)

    def set_brake(self, on: bool) -> None:
        if on and not self.braked:
            self._q_lock = lengths_and_jacobian(self.y, self.p.geom)[0]
        self.braked = on

    def step(self, tau_n: Array, w_ext: Array) -> None:
        """Advance one fixed step under actuator forces tau [N] and external generalized force W_ext."""
        p, h = self.p, self.p.step_s
        if self._steps % p.body_update_steps == 0:
            self._refresh_body()
        self._steps += 1
        q, jd = lengths_and_jacobian(self.y, p.geom)
        # Joint-space diagonal terms, combined so one product builds the whole left-hand side.
        w_q = self._m_act + h * p.actuator_friction_n_s_per_m
        f_q = np.zeros(4) if self.braked else tau_n.copy()
        if self.braked:
            w_q = w_q + (h * p.brake_damping_n_s_per_m + h * h * p.brake_stiffness_n_per_m)
            f_q -= p.brake_stiffness_n_per_m * (q - self._q_lock)
        lo, hi = q < self._q_lo, q > self._q_hi
        self.end_stop = lo | hi
        if self.end_stop.any():
            w_q = w_q + self.end_stop * (h * p.end_stop_damping_n_s_per_m + h * h * p.end_stop_stiffness_n_per_m)
            over = np.where(lo, q - self._q_lo, 0.0) + np.where(hi, q - self._q_hi, 0.0)
            f_q -= p.end_stop_stiffness_n_per_m * over
        jt = jd.T
        lhs = self._m_y + h * self._d_y + (jt * w_q) @ jd
        rhs = self._m_y @ self.yd + jt @ (self._m_act * (jd @ self.yd) + h * f_q) + h * (w_ext + self._w_g)
        self.yd = np.linalg.solve(lhs, rhs)
        self.y = self.y + h * self.yd
        self.t_s += h
