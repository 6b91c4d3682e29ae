"""The simulated 3UPS+RPU robot: a rigid platform driven by four prismatic actuators.

Equation of motion in the pose coordinates y = (xm, zm, theta, psi):

    (M_y(y) + J_D^T M_act J_D) y'' = W_ext + W_g(y) + J_D^T tau - (D_y + J_D^T B_act J_D) y'

integrated with a fixed step of 2 ms (``step_s``) by linearly implicit Euler: damping, brake and
end-stop springs are taken at the new velocity, so the stiff brake and end stops are stable at that
step.  ``J_D`` is re-evaluated at every step: near det J_D = 0, J_D^T tau has no component along the
platform's free direction, the actuators can no longer balance a wrench there, and the platform really
drifts through the singularity.  M_y and W_g (which only rotate with theta, psi) are refreshed every
``body_update_steps`` steps (5: every 10 ms).
Velocity-product terms (Coriolis, centrifugal, J_D' y') are left out: below 1 N at the < 1 rad/s
reached here, against ~100 N of gravity.

Why 2 ms resolves what matters: the command is held for the 10 ms control period (five steps per
zero-order hold); the actuators' own time constant M_act / B_act is 19.7 kg / 300 N·s/m = 66 ms (33
steps); the fastest resolved closed-loop mode, the drives' position loop (2e5 N/m on 19.7 kg, 100
rad/s), has h omega = 0.2, and the PD+G loop at its defaults (5e4 N/m, 50 rad/s) 0.1, where implicit
Euler adds a damping ratio of about h omega / 2 = 0.05 against the 0.15 of B_act alone.  The brake
(2250 rad/s) and end stops (320 rad/s) are not resolved at 1 ms either: they are stiff springs that
the implicit step keeps stable at any h.  Against 1 ms, the held 20 N·m at the T2 pose deflects psi by
the same 0.0712 rad and the T1 end pose runs away at the same 2.6 s (tests/test_sim.py's cases); the
experiments' metrics move in the third digit.  A driver period that is not a whole number of 2 ms
steps is integrated at 1 ms (``set_step``).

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

from controlcore import _kernels
from controlcore.dynamics import BodyParams
from controlcore.kinematics import PAPER_GEOMETRY, Geometry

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
    step_s: float = 0.002
    body_update_steps: int = 5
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

    The step is compiled (``_kernels.plant_step``; mass_matrix and gravity_force of controlcore.dynamics
    are its numpy reference): at 4 DOFs numpy's per-call overhead would cost more than the arithmetic, and
    the plant takes five steps per control period.
    """

    def __init__(self, params: PlantParams, y0: ArrayLike) -> None:
        self.p = params
        self._y = [float(v) for v in np.asarray(y0, dtype=float)]
        self._v = [0.0, 0.0, 0.0, 0.0]
        self.t_s = 0.0
        self.braked = False
        self._q_lock = [0.0, 0.0, 0.0, 0.0]
        self._steps = 0
        self._body_every = params.body_update_steps
        self._g = params.geom._scalars
        self._step_constants(params.step_s)
        self._refresh_body()
        self.end_stop = [False, False, False, False]
        self._qj: tuple[list[float], list[list[float]]] | None = None  # kinematics() at the current pose

    @property
    def y(self) -> Array:
        """Pose [m, m, rad, rad]."""
        return np.array(self._y)

    @property
    def yd(self) -> Array:
        """Pose rates [m/s, m/s, rad/s, rad/s]."""
        return np.array(self._v)

    @property
    def step_s(self) -> float:
        """The step [s] in use: params.step_s unless set_step chose a finer one."""
        return self._h

    def set_step(self, h: float) -> None:
        """Integrate with steps of h [s] from now on (0 < h <= params.step_s)."""
        if not (0.0 < h <= self.p.step_s):
            raise ValueError(f"the plant step must be positive and at most {self.p.step_s} s")
        if h != self._h:
            self._step_constants(h)

    def _step_constants(self, h: float) -> None:
        p = self.p
        self._h = h
        # Joint-space diagonal terms (inertia + h damping + h^2 stiffness) of a free, a braked and an
        # end-stopped actuator, constant while the step is, in _kernels.plant_step's order.
        w_free = p.actuator_inertia_kg + h * p.actuator_friction_n_s_per_m
        kb = p.brake_stiffness_n_per_m
        w_brake = w_free + h * p.brake_damping_n_s_per_m + h * h * kb
        w_stop = h * p.end_stop_damping_n_s_per_m + h * h * p.end_stop_stiffness_n_per_m
        margin = p.end_stop_margin_m
        self._constants = (
            h,
            p.actuator_inertia_kg,
            w_free,
            w_brake,
            w_stop,
            kb,
            p.end_stop_stiffness_n_per_m,
            *(v - margin for v in p.geom.q_min),
            *(v + margin for v in p.geom.q_max),
            *(h * d for d in p.platform_damping),
        )

    def _refresh_body(self) -> None:
        self._m_y, self._w_g = _kernels.body_terms(self._y[2], self._y[3], self.p.body._scalars)

    def kinematics(self) -> tuple[list[float], list[list[float]]]:
        """q [m] and J_D at the current pose, plain lists not to be modified.

        Computed once per pose: the encoders read it and the next step reuses it.
        """
        if self._qj is None:
            self._qj = _kernels.ik_jd(*self._y, self._g)
        return self._qj

    def set_brake(self, on: bool) -> None:
        if on and not self.braked:
            self._q_lock = self.kinematics()[0]
        self.braked = on

    def step(self, tau_n: list[float], w_ext: list[float]) -> None:
        """Advance one fixed step under actuator forces tau [N] and external generalized force W_ext.

        Both are 4 floats (the driver's lists: the kernel reads a list fastest).
        """
        if self._steps % self._body_every == 0:
            self._refresh_body()
        self._steps += 1
        q, jd = self.kinematics()
        lock = self._q_lock if self.braked else None
        self._y, self._v, self.end_stop = _kernels.plant_step(
            self._y, self._v, q, jd, tau_n, w_ext, self._m_y, self._w_g, lock, self._constants
        )
        self._qj = None
        self.t_s += self._h
