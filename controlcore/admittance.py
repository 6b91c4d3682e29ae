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

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore import _kernels
from controlcore.dmp import MSDDesign, design_msd, zoh_coefficients, zoh_msd

__all__ = ["Admittance", "admittance_design", "coupling"]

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


def coupling(jd: ArrayLike, f_h: ArrayLike) -> Array:
    """f_C_adm = J_I^-1 J_D F_H with J_I = I (eq. 27): the Cartesian admittance in joint space.

    The numpy reference of the tick's ``_kernels.matvec4(jd_rows, f_h)``.
    """
    return np.asarray(jd, dtype=float) @ np.asarray(f_h, dtype=float)


class Admittance:
    """H_lambda(s) for the 4 Cartesian DOFs with explicit state (F_H, dF_H/dt), stepped compiled."""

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

    def step(self, e_f: Sequence[float], sing_pin: bool) -> list[float]:
        """One period with input e_F (eq. 28); ``sing_pin`` True zeroes the input. Returns F_H."""
        self._f, self._rate = _kernels.msd_step(self._coef, self._f, self._rate, self._zero if sing_pin else e_f)
        return self._f
