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

from controlcore.dynamics import BodyParams, body_terms_floats
from controlcore.kinematics import PAPER_GEOMETRY, Geometry, lengths_and_jacobian_floats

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

    The step runs in plain floats, unrolled: at 4 DOFs numpy's per-call overhead would cost more than
    the arithmetic, and the plant takes five steps per control period.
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
        self._body_every = params.body_update_steps
        self._geom = params.geom
        self._m_act = params.actuator_inertia_kg
        self._kb = params.brake_stiffness_n_per_m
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
            self._lhs_body()

    def _step_constants(self, h: float) -> None:
        p = self.p
        self._h = h
        # Joint-space diagonal terms (inertia + h damping + h^2 stiffness) of a free, a braked and an
        # end-stopped actuator, constant while the step is.
        self._w_free = p.actuator_inertia_kg + h * p.actuator_friction_n_s_per_m
        kb = p.brake_stiffness_n_per_m
        self._w_brake = self._w_free + h * p.brake_damping_n_s_per_m + h * h * kb
        self._w_stop = h * p.end_stop_damping_n_s_per_m + h * h * p.end_stop_stiffness_n_per_m
        self._h_damp = [h * d for d in p.platform_damping]

    def _refresh_body(self) -> None:
        y = self._y
        self._m_y, self._w_g = body_terms_floats(y[2], y[3], self.p.body)  # M_y flat, by rows
        self._lhs_body()

    def _lhs_body(self) -> None:
        # the upper triangle of M_y + h D_y (D_y diagonal), by rows
        hd0, hd1, hd2, hd3 = self._h_damp
        m00, m01, m02, m03, _, m11, m12, m13, _, _, m22, m23, _, _, _, m33 = self._m_y
        self._m_yd = (m00 + hd0, m01, m02, m03, m11 + hd1, m12, m13, m22 + hd2, m23, m33 + hd3)

    def kinematics(self) -> tuple[list[float], list[list[float]]]:
        """q [m] and J_D at the current pose, plain lists not to be modified.

        Computed once per pose: the encoders read it and the next step reuses it.
        """
        if self._qj is None:
            self._qj = lengths_and_jacobian_floats(*self._y, self.p.geom)
        return self._qj

    def set_brake(self, on: bool) -> None:
        if on and not self.braked:
            self._q_lock = self.kinematics()[0]
        self.braked = on

    def step(self, tau_n: list[float], w_ext: list[float]) -> None:
        """Advance one fixed step under actuator forces tau [N] and external generalized force W_ext.

        Both are 4 plain floats (the driver's lists): numpy scalars would work, but each operation on them
        costs several times a float's.
        """
        h = self._h
        if self._steps % self._body_every == 0:
            self._refresh_body()
        self._steps += 1
        y0, y1, y2, y3 = self._y
        v0, v1, v2, v3 = self._v
        qj = self._qj  # kinematics(), inlined
        q, jd = qj if qj is not None else lengths_and_jacobian_floats(y0, y1, y2, y3, self._geom)
        # Rows of J_D per actuator; the RPU limb's row is (d0, d1, 0, 0), and its zero terms are left out
        # below (adding them would change nothing but the sign of a zero).
        (a0, a1, a2, a3), (b0, b1, b2, b3), (c0, c1, c2, c3), (d0, d1, _, _) = jd
        # Joint-space diagonal terms w and forces f per actuator.
        q0, q1, q2, q3 = q
        if self.braked:
            kb, (k0, k1, k2, k3) = self._kb, self._q_lock
            wa = wb = wc = wd = self._w_brake
            fa, fb, fc, fd = -kb * (q0 - k0), -kb * (q1 - k1), -kb * (q2 - k2), -kb * (q3 - k3)
        else:
            wa = wb = wc = wd = self._w_free
            fa, fb, fc, fd = tau_n
        (lo0, lo1, lo2, lo3), (hi0, hi1, hi2, hi3) = lo, hi = self._q_lo, self._q_hi
        if lo0 <= q0 <= hi0 and lo1 <= q1 <= hi1 and lo2 <= q2 <= hi2 and lo3 <= q3 <= hi3:
            if True in self.end_stop:
                self.end_stop = [False, False, False, False]
        else:
            w, f = [wa, wb, wc, wd], [fa, fb, fc, fd]
            ks = self.p.end_stop_stiffness_n_per_m
            for i in range(4):
                over = q[i] - hi[i] if q[i] > hi[i] else q[i] - lo[i] if q[i] < lo[i] else 0.0
                self.end_stop[i] = over != 0.0
                if over != 0.0:
                    w[i] += self._w_stop
                    f[i] -= ks * over
            (wa, wb, wc, wd), (fa, fb, fc, fd) = w, f
        m_act = self._m_act
        # g_i = m_act (J v)_i + h f_i: the actuators' momentum and impulse, mapped back by J^T below.
        ga = m_act * (a0 * v0 + a1 * v1 + a2 * v2 + a3 * v3) + h * fa
        gb = m_act * (b0 * v0 + b1 * v1 + b2 * v2 + b3 * v3) + h * fb
        gc = m_act * (c0 * v0 + c1 * v1 + c2 * v2 + c3 * v3) + h * fc
        gd = m_act * (d0 * v0 + d1 * v1) + h * fd
        # lhs = M_y + h D_y + J^T diag(w) J, symmetric positive definite: the upper triangle suffices.
        m00, m01, m02, m03, m11, m12, m13, m22, m23, m33 = self._m_yd
        xa, xb, xc, xd = wa * a0, wb * b0, wc * c0, wd * d0
        l00 = m00 + xa * a0 + xb * b0 + xc * c0 + xd * d0
        l01 = m01 + xa * a1 + xb * b1 + xc * c1 + xd * d1
        l02 = m02 + xa * a2 + xb * b2 + xc * c2
        l03 = m03 + xa * a3 + xb * b3 + xc * c3
        xa, xb, xc, xd = wa * a1, wb * b1, wc * c1, wd * d1
        l11 = m11 + xa * a1 + xb * b1 + xc * c1 + xd * d1
        l12 = m12 + xa * a2 + xb * b2 + xc * c2
        l13 = m13 + xa * a3 + xb * b3 + xc * c3
        xa, xb, xc = wa * a2, wb * b2, wc * c2
        l22 = m22 + xa * a2 + xb * b2 + xc * c2
        l23 = m23 + xa * a3 + xb * b3 + xc * c3
        xa, xb, xc = wa * a3, wb * b3, wc * c3
        l33 = m33 + xa * a3 + xb * b3 + xc * c3
        # rhs = M_y v + J^T g + h (W_ext + W_g)
        n00, n01, n02, n03, n10, n11, n12, n13, n20, n21, n22, n23, n30, n31, n32, n33 = self._m_y
        e0, e1, e2, e3 = w_ext
        w0, w1, w2, w3 = self._w_g
        r0 = n00 * v0 + n01 * v1 + n02 * v2 + n03 * v3 + a0 * ga + b0 * gb + c0 * gc + d0 * gd + h * (e0 + w0)
        r1 = n10 * v0 + n11 * v1 + n12 * v2 + n13 * v3 + a1 * ga + b1 * gb + c1 * gc + d1 * gd + h * (e1 + w1)
        r2 = n20 * v0 + n21 * v1 + n22 * v2 + n23 * v3 + a2 * ga + b2 * gb + c2 * gc + h * (e2 + w2)
        r3 = n30 * v0 + n31 * v1 + n32 * v2 + n33 * v3 + a3 * ga + b3 * gb + c3 * gc + h * (e3 + w3)
        # lhs v = rhs by linalg4.solve_spd4_upper's Cholesky, inlined (the same operations in the same order)
        if l00 <= 0.0:
            raise ValueError("matrix is not positive definite")
        sqrt = math.sqrt
        c00 = sqrt(l00)
        c10, c20, c30 = l01 / c00, l02 / c00, l03 / c00
        s1 = l11 - c10 * c10
        if s1 <= 0.0:
            raise ValueError("matrix is not positive definite")
        c11 = sqrt(s1)
        c21, c31 = (l12 - c20 * c10) / c11, (l13 - c30 * c10) / c11
        s2 = l22 - c20 * c20 - c21 * c21
        if s2 <= 0.0:
            raise ValueError("matrix is not positive definite")
        c22 = sqrt(s2)
        c32 = (l23 - c30 * c20 - c31 * c21) / c22
        s3 = l33 - c30 * c30 - c31 * c31 - c32 * c32
        if s3 <= 0.0:
            raise ValueError("matrix is not positive definite")
        c33 = sqrt(s3)
        z0 = r0 / c00
        z1 = (r1 - c10 * z0) / c11
        z2 = (r2 - c20 * z0 - c21 * z1) / c22
        z3 = (r3 - c30 * z0 - c31 * z1 - c32 * z2) / c33
        v3 = z3 / c33
        v2 = (z2 - c32 * v3) / c22
        v1 = (z1 - c21 * v2 - c31 * v3) / c11
        v0 = (z0 - c10 * v1 - c20 * v2 - c30 * v3) / c00
        self._v = [v0, v1, v2, v3]
        self._y = [y0 + h * v0, y1 + h * v1, y2 + h * v2, y3 + h * v3]
        self._qj = None
        self.t_s += h
