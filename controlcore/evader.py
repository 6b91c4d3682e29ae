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
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["DIRECTIONS", "Evader", "EvaderParams"]

Array = NDArray[np.float64]

# The four direction choices (d_1, d_2) of eq. 24.
DIRECTIONS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])

_DIRS = [tuple(d) for d in DIRECTIONS.tolist()]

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
    dt_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "ki"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"evader gain {name} must be finite and non-negative")
        for name in ("omega_lim_deg", "det_lim", "dt_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"evader {name} must be positive and finite")


class Evader:
    """Explicit state: per-limb integrators of both indices, per-limb directions and forces.

    The state is kept in plain floats (numpy scalar arithmetic costs ten times more on the tick);
    ``int_omega``, ``int_det``, ``directions`` and ``force`` read it as arrays.
    """

    def __init__(self, params: EvaderParams | None = None) -> None:
        self.p = params or EvaderParams()
        self.reset()

    def reset(self) -> None:
        self._int = ([0.0] * 4, [0.0] * 4)  # [int e_Omega dt], [int e_J dt] per limb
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
        return np.array(self._int[0])

    @property
    def int_det(self) -> Array:
        return np.array(self._int[1])

    @property
    def directions(self) -> Array:
        return np.array(self._dirs)

    def errors(self, omega_min_deg: float, det_jd: float) -> tuple[float, float]:
        """(e_Omega, e_J) of eqs. 19 and 21; positive below the limits."""
        return 1.0 - omega_min_deg / self.p.omega_lim_deg, 1.0 - abs(det_jd) / self.p.det_lim

    def update(self, omega_min_deg: float, pair: tuple[int, int], det_jd: float, score: Score) -> Array:
        """One period; returns f_C_eva (4,) in joint space [N]."""
        return np.array(self.update_floats(omega_min_deg, pair, det_jd, score))

    def update_floats(self, omega_min_deg: float, pair: tuple[int, int], det_jd: float, score: Score) -> list[float]:
        """``update`` with f_C_eva as a plain list (the tick's path)."""
        p = self.p
        dt, ki = p.dt_s, p.ki
        e_om, e_j = 1.0 - omega_min_deg / p.omega_lim_deg, 1.0 - abs(det_jd) / p.det_lim
        prev = self._e_prev if self._e_prev is not None else (e_om, e_j)
        de_om, de_j = (e_om - prev[0]) / dt, (e_j - prev[1]) / dt
        self._e_prev = (e_om, e_j)
        on_om, on_j = e_om > 0.0, e_j > 0.0
        self.active = on_om or on_j
        i_om, i_det = self._int
        if not self.active:
            # eq. 25: P and D cancelled, every integrator discharges to 0, force = integral action.
            # Unrolled over the 4 limbs (the tick's most frequent branch); "0.0 if v < 0.0 else v" is
            # max(v, 0.0) without the call.
            s_om, s_j = e_om * dt, e_j * dt
            o0, o1, o2, o3 = i_om
            o0, o1, o2, o3 = o0 + s_om, o1 + s_om, o2 + s_om, o3 + s_om
            o0, o1 = (0.0 if o0 < 0.0 else o0), (0.0 if o1 < 0.0 else o1)
            o2, o3 = (0.0 if o2 < 0.0 else o2), (0.0 if o3 < 0.0 else o3)
            j0, j1, j2, j3 = i_det
            j0, j1, j2, j3 = j0 + s_j, j1 + s_j, j2 + s_j, j3 + s_j
            j0, j1 = (0.0 if j0 < 0.0 else j0), (0.0 if j1 < 0.0 else j1)
            j2, j3 = (0.0 if j2 < 0.0 else j2), (0.0 if j3 < 0.0 else j3)
            i_om[:] = o0, o1, o2, o3
            i_det[:] = j0, j1, j2, j3
            d0, d1, d2, d3 = self._dirs
            self._force = [d0 * ki * (o0 + j0), d1 * ki * (o1 + j1), d2 * ki * (o2 + j2), d3 * ki * (o3 + j3)]
            self.pair = None
            return self._force
        i, j = pair
        # eqs. 20, 22, 23 for limbs i and j, unrolled over the two indices: P + D + I for an index below
        # its limit, the integral alone, discharging and clamped at 0 (max(v, 0.0) without the call),
        # for one above it
        s_om, s_j = e_om * dt, e_j * dt
        o_i, o_j, j_i, j_j = i_om[i] + s_om, i_om[j] + s_om, i_det[i] + s_j, i_det[j] + s_j
        if on_om:
            pd = p.kp * e_om + p.kd * de_om
            mag_i, mag_j = 0.0 + (pd + ki * o_i), 0.0 + (pd + ki * o_j)
        else:
            o_i, o_j = (0.0 if o_i < 0.0 else o_i), (0.0 if o_j < 0.0 else o_j)
            mag_i, mag_j = 0.0 + ki * o_i, 0.0 + ki * o_j
        if on_j:
            pd = p.kp * e_j + p.kd * de_j
            mag_i, mag_j = mag_i + (pd + ki * j_i), mag_j + (pd + ki * j_j)
        else:
            j_i, j_j = (0.0 if j_i < 0.0 else j_i), (0.0 if j_j < 0.0 else j_j)
            mag_i, mag_j = mag_i + ki * j_i, mag_j + ki * j_j
        i_om[i], i_om[j], i_det[i], i_det[j] = o_i, o_j, j_i, j_j
        mag_i, mag_j = (0.0 if mag_i < 0.0 else mag_i), (0.0 if mag_j < 0.0 else mag_j)
        # eq. 24's four candidates, in the order of DIRECTIONS: d |f_C| for d = +1, -1 on limbs i and j
        up_i, down_i, up_j, down_j = 1.0 * mag_i, -1.0 * mag_i, 1.0 * mag_j, -1.0 * mag_j
        f = self._force
        candidates = [f.copy(), f.copy(), f.copy(), f.copy()]
        (c0, c1, c2, c3) = candidates
        c0[i], c0[j], c1[i], c1[j] = up_i, up_j, up_i, down_j
        c2[i], c2[j], c3[i], c3[j] = down_i, up_j, down_i, down_j
        inside, omega = score(candidates)
        value = list(omega)
        if any(inside):
            value = [v if o else -math.inf for v, o in zip(value, inside, strict=True)]
        # the first highest value, as max(range(4), key=value.__getitem__) finds it
        v0, v1, v2, v3 = value
        best, top = 0, v0
        if v1 > top:
            best, top = 1, v1
        if v2 > top:
            best, top = 2, v2
        if v3 > top:
            best = 3
        d_i, d_j = self._dirs[i], self._dirs[j]
        current = (0 if d_j > 0 else 1) if d_i > 0 else (2 if d_j > 0 else 3)
        if value[current] >= value[best]:
            best = current  # ties (e.g. a zero magnitude) keep the directions already in use
        new_i, new_j = _DIRS[best]
        if self.pair == pair and (new_i != d_i or new_j != d_j):
            self.flips += 1
        self._dirs[i], self._dirs[j] = new_i, new_j
        self._force = candidates[best]
        self.pair = pair
        return self._force
