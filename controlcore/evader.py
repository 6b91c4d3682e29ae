"""Type II singularity evader: a PID per limb on the OTS angle and on det J_D (paper sec. V.B, eqs. 19-25).

Active when Omega_min < Omega_lim or |det J_D| < |J_D|_lim.  The two limbs of the Omega_min pair get

    e_Omega = 1 - Omega_min / Omega_lim,   e_J = 1 - |det J_D| / |J_D|_lim               (eqs. 19, 21)
    |f_C|_l = Kp e + Kd e' + Ki [int e]_l   for each index below its limit               (eqs. 20, 22, 23)
    f_C(l_1) = d_1 |f_C|_l1,  f_C(l_2) = d_2 |f_C|_l2                                     (eq. 24)

with the directions d in {+1, -1}^2 chosen by a virtual look-ahead: the caller's ``score`` says, for each of
the four candidate coupling vectors, whether the DMP's next reference stays inside the actuator ranges
and what Omega_min it would give; the evader takes the highest Omega_min among those inside.  Limbs
outside the pair keep their previous force and integrators (no chattering when the pair changes).

An index above its limit contributes only its integrator, discharging (e < 0) and clamped at 0; once
both are above, every limb's force is its integral action with its last direction (eq. 25).

Decisions where the paper is silent: the PID magnitude is clamped at >= 0 (a negative P + D would turn
the remembered direction round, and after exit the integrators would pull towards the singularity);
the derivative is the backward difference of e over one period.

While the loop stops an exercise (controlcore.loop), ``margin`` > 1 raises both limits by that factor: at
the limit itself the evader holds Omega_min where the measurement's noise decides which side the brakes
close on, so a stop aims a little outside the band instead.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controlcore import _kernels

__all__ = ["DIRECTIONS", "Evader", "EvaderParams"]

Array = NDArray[np.float64]

# The four direction choices (d_1, d_2) of eq. 24.
DIRECTIONS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])

# score(candidates) -> (inside, omega): four candidate coupling vectors as rows of plain floats in, per
# candidate whether the DMP's next reference stays inside the actuator ranges and its Omega_min out.
Score = Callable[[list[list[float]]], tuple[Sequence[bool], Sequence[float]]]


@dataclass(frozen=True)
class EvaderParams:
    kp: float = 5.0
    kd: float = 0.1
    ki: float = 10.0
    omega_lim_deg: float = 2.0
    det_lim: float = 0.015

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "ki"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"evader gain {name} must be finite and non-negative")
        for name in ("omega_lim_deg", "det_lim"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"evader {name} must be positive and finite")


class Evader:
    """Explicit state: per-limb integrators of both indices, per-limb directions and forces.

    The period's arithmetic is compiled (``_kernels.evader_step``, eqs. 20-25); the state is kept in lists
    of floats, and ``int_omega``, ``int_det``, ``directions`` and ``force`` read it as arrays.
    ``dt_s`` is the control period of the integrators and the derivative: the caller's
    (ControllerConfig.dt_s for the combined controller).
    """

    def __init__(self, params: EvaderParams | None = None, *, dt_s: float) -> None:
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError("the evader's dt_s must be a positive period in s")
        self.p = p = params or EvaderParams()
        self.dt_s = dt_s
        self._gains = (float(p.kp), float(p.kd), float(p.ki), float(dt_s))
        self.margin = 1.0
        self.reset()

    def reset(self) -> None:
        self._int_omega = [0.0] * 4  # [int e_Omega dt] per limb
        self._int_det = [0.0] * 4  # [int e_J dt] per limb
        self._dirs = [1.0] * 4
        self._force = [0.0] * 4
        self.active = False
        self.pair: tuple[int, int] | None = None
        self.flips = 0
        self._e_prev: tuple[float, float] | None = None

    @property
    def force(self) -> Array:
        """f_C_eva of the last period [N]."""
        return np.array(self._force)

    @property
    def int_omega(self) -> Array:
        return np.array(self._int_omega)

    @property
    def int_det(self) -> Array:
        return np.array(self._int_det)

    @property
    def directions(self) -> Array:
        return np.array(self._dirs)

    def errors(self, omega_min_deg: float, det_jd: float) -> tuple[float, float]:
        """(e_Omega, e_J) of eqs. 19 and 21; positive below the limits (times ``margin``)."""
        k = self.margin
        return 1.0 - omega_min_deg / (k * self.p.omega_lim_deg), 1.0 - abs(det_jd) / (k * self.p.det_lim)

    def set_margin(self, margin: float) -> None:
        """Raise both limits by ``margin`` (1: the paper's limits); the next derivative restarts from 0."""
        if margin != self.margin:
            self.margin = margin
            self._e_prev = None

    def update(self, omega_min_deg: float, pair: tuple[int, int], det_jd: float, score: Score) -> list[float]:
        """One period; returns f_C_eva (4 floats) in joint space [N].

        ``score`` is called only while active (an index below its limit), with the four candidates.
        """
        e = self.errors(omega_min_deg, det_jd)
        e_prev = e if self._e_prev is None else self._e_prev
        self._e_prev = e
        self.active = e[0] > 0.0 or e[1] > 0.0
        responsible = pair if self.active else None
        before = self._dirs
        self._int_omega, self._int_det, self._dirs, self._force = _kernels.evader_step(
            self._int_omega, self._int_det, self._dirs, self._force, e, e_prev, responsible, self._gains, score
        )
        if responsible is not None and self.pair == pair:
            i, j = pair
            self.flips += self._dirs[i] != before[i] or self._dirs[j] != before[j]
        self.pair = responsible
        return self._force
