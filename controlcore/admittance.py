"""The admittance model embedded as a coupling term of the joint-space DMP (paper sec. VI, eqs. 26-29).

Per Cartesian DOF lambda a second-order filter H_lambda(s) turns the admittance error into F_H (eq. 28),
and F_H enters the joint-space DMP through f_C_adm = J_I^-1 J_D F_H with J_I = I (eq. 27).

Gain, a correction: the overall static gain of force to pose must be G_adm = G_DMP * G_H (sec. VI, item 2),
so H needs G_H = G_adm / G_DMP.  Eq. 29 sets K_H = G_adm / G_DMP, which as the stiffness of
1 / (M_H s^2 + D_H s + K_H) gives the inverse gain; here H(s) = 1 / (m s^2 + d s + k) with
k = G_DMP / G_adm and (m, d) from eq. 8 for the settling time t_s_adm, so H(0) = G_adm / G_DMP.

Discretisation: exact under a zero-order hold of e_F over each period (dmp.zoh_msd).

sing_pin (sec. VI): while the robot is singular the *input* of H is held at 0, so F_H decays with H's
own dynamics instead of dropping to 0.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore.dmp import MSDDesign, design_msd, zoh_coefficients, zoh_msd, zoh_step

__all__ = ["Admittance", "admittance_design"]

Array = NDArray[np.float64]


def admittance_design(
    gain_adm: ArrayLike, settling_adm_s: ArrayLike, gain_dmp: float, rule: str = "exact"
) -> MSDDesign:
    """H_lambda as a mass-spring-damper with static gain G_adm / G_DMP and 2 % settling t_s_adm (eq. 29)."""
    g_adm = np.asarray(gain_adm, dtype=float)
    if not (np.all(np.isfinite(g_adm)) and np.all(g_adm > 0.0)):
        raise ValueError("gain_adm must be positive and finite")
    if not (gain_dmp > 0.0 and np.isfinite(gain_dmp)):
        raise ValueError("gain_dmp must be positive and finite")
    return design_msd(g_adm / gain_dmp, settling_adm_s, rule)


class Admittance:
    """H_lambda(s) for the 4 Cartesian DOFs with explicit state (F_H, dF_H/dt), kept in plain floats."""

    def __init__(self, design: MSDDesign, dt_s: float) -> None:
        self.design = design
        self._coef = zoh_coefficients(*zoh_msd(design, dt_s))
        self._zero = [0.0] * design.k.size
        self.reset()

    def reset(self) -> None:
        self._f = self._rate = self._zero

    @property
    def f_h(self) -> Array:
        """F_H of the last period."""
        return np.array(self._f)

    def step(self, e_f: Array, sing_pin: bool) -> Array:
        """One period with input e_F (eq. 28); ``sing_pin`` True zeroes the input. Returns F_H."""
        return np.array(
            self.step_floats(np.broadcast_to(np.asarray(e_f, dtype=float), (len(self._f),)).tolist(), sing_pin)
        )

    def step_floats(self, e_f: list[float], sing_pin: bool) -> list[float]:
        """``step`` in plain floats (the tick's path)."""
        self._f, self._rate = zoh_step(self._coef, self._f, self._rate, self._zero if sing_pin else e_f)
        return self._f

    @staticmethod
    def coupling(jd: Array, f_h: Array) -> Array:
        """f_C_adm = J_I^-1 J_D F_H with J_I = I (eq. 27): the Cartesian admittance in joint space."""
        return jd @ f_h

    @staticmethod
    def coupling_floats(jd: list[list[float]], f_h: list[float]) -> list[float]:
        """``coupling`` with J_D's rows and F_H as plain lists (the tick's path).

        Each row's four products are summed as (0 + 2) + (1 + 3): the 4-wide SIMD sum of the BLAS
        dgemv that numpy runs for ``jd @ f_h``, so the result keeps its bits.
        """
        (a0, a1, a2, a3), (b0, b1, b2, b3), (c0, c1, c2, c3), (d0, d1, d2, d3) = jd
        f0, f1, f2, f3 = f_h
        return [
            (a0 * f0 + a2 * f2) + (a1 * f1 + a3 * f3),
            (b0 * f0 + b2 * f2) + (b1 * f1 + b3 * f3),
            (c0 * f0 + c2 * f2) + (c1 * f1 + c3 * f3),
            (d0 * f0 + d2 * f2) + (d1 * f1 + d3 * f3),
        ]
