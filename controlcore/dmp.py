"""Dynamic Movement Primitives designed as a mass-spring-damper (paper sec. III, eqs. 1-9).

Per DOF, with the coupling input f_C (eq. 5):

    tau^2 M y'' = K (g - y) - D tau y' + f(x) + f_C,     tau x' = -alpha_x x        (eqs. 1, 4, 5)
    f(x) = sum_i w_i Psi_i(x) x / sum_i Psi_i(x),  Psi_i = exp(-h_i (x - c_i)^2)     (eqs. 2, 3)

With M = m / tau^2, D = d / tau, K = k (eq. 9) the tau's cancel: ``m y'' + d y' + k y = k g + f(x) + f_C``,
a mass-spring-damper whose dynamics do not depend on the length of the trajectory.  (m, d, k) come
from the static gain G and the 2 % settling time t_s of a critically damped system (eq. 8).

Design rule, a decision: eq. 39 takes t_s = 4 / omega_n, the envelope rule of an underdamped system.
For the double pole of a critically damped one, ``1 - (1 + omega_n t) exp(-omega_n t)`` is still 9.2 %
short at omega_n t = 4 and enters the 2 % band only at omega_n t = 5.834.  ``design_msd`` uses that
exact constant by default, so the designed t_s is the one the response shows; ``rule="paper"`` keeps
eq. 8 literally (k = 1/G, d = t_s k / 2, m = d^2 / (4 k): for G = 0.001 m/N, t_s = 0.2 s that is
k = 1000 N/m, d = 100 N·s/m, m = 2.5 kg, the paper's sec. VII.B numbers).

Discretisation: the linear part is integrated exactly under a zero-order hold of its input
k g + f(x) + f_C over each period (matrix exponential, computed once); the phase exactly,
x_{n+1} = x_n exp(-alpha_x dt / tau).  The forcing term is learned by locally weighted regression
(eq. 2 with s = x) from a demonstration table sampled at dt.  The step itself is compiled
(``_kernels.msd_step``); tests compare it with Phi and Gamma of ``zoh_msd`` applied in numpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import expm

from controlcore import _kernels

__all__ = [
    "DMP",
    "SETTLING_2PCT_CRITICAL",
    "MSDDesign",
    "PhaseBasis",
    "design_msd",
    "zoh_coefficients",
    "zoh_msd",
]

Array = NDArray[np.float64]

# omega_n t at which the critically damped step response 1 - (1 + w t) e^(-w t) reaches 98 %.
SETTLING_2PCT_CRITICAL = 5.8335
# Basis functions per second of demonstration: corners of a 0.02 m/s ramp are then rounded by < 1.5 mm.
BASIS_PER_S = 10.0
# Basis functions beyond this many spacings from the phase weigh < exp(-18) and are not evaluated.
WINDOW = 6


@dataclass(frozen=True)
class MSDDesign:
    """Mass [kg], damping [N·s/m] and stiffness [N/m] per DOF (virtual units for angles and lengths)."""

    m: Array
    d: Array
    k: Array

    @property
    def gain(self) -> Array:
        return 1.0 / self.k

    @property
    def omega_n(self) -> Array:
        return np.sqrt(self.k / self.m)


def design_msd(gain: ArrayLike, settling_s: ArrayLike, rule: str = "exact") -> MSDDesign:
    """Eq. 8: a critically damped m, d, k with static gain ``gain`` and 2 % settling time ``settling_s``."""
    g = np.atleast_1d(np.asarray(gain, dtype=float))
    ts = np.atleast_1d(np.asarray(settling_s, dtype=float))
    g, ts = np.broadcast_arrays(g, ts)
    if not (np.all(np.isfinite(g)) and np.all(g > 0.0)):
        raise ValueError("gain must be positive and finite")
    if not (np.all(np.isfinite(ts)) and np.all(ts > 0.0)):
        raise ValueError("settling_s must be a positive time in s")
    k = 1.0 / g
    if rule == "paper":
        d = ts * k / 2.0
        m = d**2 / (4.0 * k)
    elif rule == "exact":
        wn = SETTLING_2PCT_CRITICAL / ts
        m = k / wn**2
        d = 2.0 * np.sqrt(k * m)
    else:
        raise ValueError(f"rule must be 'exact' or 'paper', got {rule!r}")
    return MSDDesign(m=m.copy(), d=d.copy(), k=k.copy())


def zoh_msd(design: MSDDesign, dt_s: float) -> tuple[Array, Array]:
    """Exact discretisation of m y'' + d y' + k y = u under a zero-order hold of u.

    Returns Phi (n, 2, 2) and Gamma (n, 2) with [y, v]_{k+1} = Phi [y, v]_k + Gamma u_k.
    """
    n = design.k.size
    phi = np.empty((n, 2, 2))
    gam = np.empty((n, 2))
    for i in range(n):  # configure time only
        a = np.zeros((3, 3))
        a[0, 1] = 1.0
        a[1, 0] = -design.k[i] / design.m[i]
        a[1, 1] = -design.d[i] / design.m[i]
        a[1, 2] = 1.0 / design.m[i]
        e = expm(a * dt_s)
        phi[i] = e[:2, :2]
        gam[i] = e[:2, 2]
    return phi, gam


def zoh_coefficients(phi: Array, gamma: Array) -> tuple[list[float], ...]:
    """Phi, Gamma of zoh_msd as the compiled step's rows (p00, p01, p10, p11, g0, g1), each over the DOFs.

    ``_kernels.msd_step(coef, y, v, u, *more)`` is then [y, v] <- Phi [y, v] + Gamma (u + sum(more)) per DOF.
    """
    return (*phi.reshape(-1, 4).T.tolist(), *gamma.T.tolist())


@dataclass(frozen=True)
class PhaseBasis:
    """Radial basis functions on the canonical phase (eqs. 2-4), shared by position and force (eq. 13).

    Centres are evenly spaced in time over the demonstration's length tau, each Gaussian one spacing wide
    in time; evaluation sums only the WINDOW nearest ones.
    """

    tau_s: float
    dt_s: float
    alpha_x: float
    centers: Array
    widths: Array
    spacing_s: float

    @classmethod
    def for_duration(cls, tau_s: float, dt_s: float, alpha_x: float = 4.0, n_basis: int | None = None) -> PhaseBasis:
        if not (tau_s > 0.0 and dt_s > 0.0 and alpha_x > 0.0):
            raise ValueError("tau_s, dt_s and alpha_x must be positive")
        nb = n_basis or max(20, round(BASIS_PER_S * tau_s))
        if nb < 2:
            raise ValueError("n_basis must be at least 2")
        spacing = tau_s / (nb - 1)
        centers = np.exp(-alpha_x * np.arange(nb) * spacing / tau_s)
        sigma_x = alpha_x / tau_s * centers * spacing  # dx = -alpha/tau x dt
        return cls(tau_s, dt_s, alpha_x, centers, 1.0 / (2.0 * sigma_x**2), spacing)

    @property
    def decay(self) -> float:
        """x_{n+1} / x_n over one period (eq. 4 integrated exactly)."""
        return math.exp(-self.alpha_x * self.dt_s / self.tau_s)

    def phase(self, rows: int) -> Array:
        return np.asarray(self.decay ** np.arange(rows), dtype=np.float64)

    def fit(self, target: Array) -> Array:
        """LWR weights (n_basis, n) so that sum w Psi x / sum Psi approximates ``target`` (T, n) row by row."""
        x = self.phase(target.shape[0])
        nb = self.centers.size
        weights = np.zeros((nb, target.shape[1]))
        rows_per_centre = self.spacing_s / self.dt_s
        reach = math.ceil((WINDOW + 1) * rows_per_centre)
        for i in range(nb):  # configure time only
            c = round(i * rows_per_centre)
            lo, hi = max(0, c - reach), min(target.shape[0], c + reach + 1)
            psi = np.exp(-self.widths[i] * (x[lo:hi] - self.centers[i]) ** 2)
            den = psi @ (x[lo:hi] ** 2)
            if den > 1e-300:
                weights[i] = (psi * x[lo:hi]) @ target[lo:hi] / den
        return weights

    def evaluate(self, weights: Array, x: float) -> Array:
        """sum_i w_i Psi_i(x) x / sum_i Psi_i(x) (eqs. 2 and 13), shape (n,)."""
        s, scale = self.terms(weights, x)
        return s * scale

    def terms(self, weights: Array, x: float) -> tuple[Array, float]:
        """evaluate's two factors: sum_i w_i Psi_i(x) (n,) and x / sum_i Psi_i(x) (0 where x <= 0)."""
        if x <= 0.0:
            return np.zeros(weights.shape[1]), 0.0
        i0 = round(-math.log(x) * self.tau_s / (self.alpha_x * self.spacing_s))
        lo = min(max(0, i0 - WINDOW), self.centers.size - 1)
        hi = min(self.centers.size, max(lo + 1, i0 + WINDOW + 1))
        d = x - self.centers[lo:hi]
        arg = self.widths[lo:hi] * (d * d)
        # shifted by the smallest exponent so the normalising sum is >= 1 even far past the last centre;
        # the ufuncs' own reductions (ndarray.min and .sum add a Python layer over the same ones)
        psi = np.exp(np.minimum.reduce(arg) - arg)
        return psi @ weights[lo:hi], x / float(np.add.reduce(psi))


class DMP:
    """A multi-DOF DMP on one canonical phase, with explicit state (y, v, x) and a coupling input.

    Args:
        design: (m, d, k) per DOF, or one set broadcast to all DOFs.
        dt_s: the control period [s].
        n_basis: radial basis functions per DOF; default BASIS_PER_S per second of demonstration (>= 20).
        alpha_x: phase decay; x falls to exp(-alpha_x) at the end of the demonstration.
    """

    def __init__(self, design: MSDDesign, dt_s: float = 0.01, n_basis: int | None = None, alpha_x: float = 4.0):
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError("dt_s must be a positive period in s")
        if not (alpha_x > 0.0 and math.isfinite(alpha_x)):
            raise ValueError("alpha_x must be positive")
        if n_basis is not None and n_basis < 2:
            raise ValueError("n_basis must be at least 2")
        self.design = design
        self.dt_s = dt_s
        self.alpha_x = alpha_x
        self.n_basis = n_basis
        self.fitted_ = False

    # -- learning ------------------------------------------------------------------------------------
    def fit(self, demo: ArrayLike) -> DMP:
        """Learn the forcing term of eq. 2 from a (T, n) demonstration sampled at dt (LWR)."""
        yd = np.asarray(demo, dtype=float)
        if yd.ndim != 2 or yd.shape[0] < 3:
            raise ValueError(f"a demonstration is a (T, n) table with T >= 3, got shape {yd.shape}")
        if not np.all(np.isfinite(yd)):
            raise ValueError("the demonstration holds non-finite values")
        n_dof = yd.shape[1]
        m, d, k = (np.broadcast_to(a, (n_dof,)).astype(float) for a in (self.design.m, self.design.d, self.design.k))
        self.m_, self.d_, self.k_ = m, d, k
        self.phi_, self.gamma_ = zoh_msd(MSDDesign(m, d, k), self.dt_s)
        self._coef = zoh_coefficients(self.phi_, self.gamma_)
        self._gains: dict[int, list[float]] = {}
        self.tau_ = (yd.shape[0] - 1) * self.dt_s
        self.y0_ = yd[0].copy()
        self.goal_ = yd[-1].copy()
        self._kg = (k * self.goal_).tolist()
        self._drive_x, self._drive_u = math.nan, self._kg
        self.basis_ = PhaseBasis.for_duration(self.tau_, self.dt_s, self.alpha_x, self.n_basis)
        self.decay_ = self.basis_.decay
        vel = np.gradient(yd, self.dt_s, axis=0)
        acc = np.gradient(vel, self.dt_s, axis=0)
        # Required forcing so that m y'' + d y' + k y = k g + f reproduces the demonstration (eq. 5, f_C = 0).
        self.weights_ = self.basis_.fit(m * acc + d * vel + k * (yd - self.goal_))
        # k g + f(x) along the nominal phase (rate 1 from x = 1, x_n by the very products the step makes),
        # tabulated once here: the tick then looks its drive up instead of evaluating the basis (a fifth
        # of its cost), and gets the same bits, the same function of the same x.
        self._drives: dict[float, list[float]] = {}
        x = 1.0
        for _ in range(yd.shape[0]):
            self._drives[x] = self._forcing_drive(x)
            x *= self.decay_
        self.fitted_ = True
        self.reset()
        return self

    # -- running -------------------------------------------------------------------------------------
    @property
    def y(self) -> Array:
        """Position, shape (n,)."""
        return np.array(self._y)

    @y.setter
    def y(self, value: ArrayLike) -> None:
        self._y = np.asarray(value, dtype=float).tolist()

    @property
    def v(self) -> Array:
        """Velocity, shape (n,)."""
        return np.array(self._v)

    @v.setter
    def v(self, value: ArrayLike) -> None:
        self._v = np.asarray(value, dtype=float).tolist()

    def reset(self, y: ArrayLike | None = None) -> None:
        """Back to the start of the demonstration (x = 1, at rest), optionally from another position."""
        self._require_fit()
        self.y = self.y0_ if y is None else y
        self._v = [0.0] * len(self._y)
        self.x = 1.0
        self.n = 0
        self._progress = 0.0

    def _require_fit(self) -> None:
        if not self.fitted_:
            raise RuntimeError("the DMP has not been fitted to a demonstration")

    def _forcing_drive(self, x: float) -> list[float]:
        """k g + f(x), the uncoupled input at phase x."""
        s, scale = self.basis_.terms(self.weights_, x)
        return [kg + v * scale for kg, v in zip(self._kg, s.tolist(), strict=True)]

    def _drive(self, x: float) -> list[float]:
        """k g + f(x): from the table on the nominal phase, else evaluated and kept for the next call
        (after a slowed phase the look-ahead and the step share it)."""
        u = self._drives.get(x)
        if u is None:
            if x != self._drive_x:
                self._drive_x, self._drive_u = x, self._forcing_drive(x)
            u = self._drive_u
        return u

    def step(self, f_c: ArrayLike | None = None, rate: float = 1.0) -> Array:
        """Advance one period under coupling f_C (held over the period); returns the new position.

        ``rate`` scales the phase's speed (tau -> tau / rate, eq. 4): 1 runs the demonstration as
        learned, 0 holds the phase, so the MSD comes to rest on the trajectory (a stop along the DMP).
        """
        if not self.fitted_:
            self._require_fit()
        f = () if f_c is None else (np.broadcast_to(np.asarray(f_c, dtype=float), (len(self._y),)).tolist(),)
        return np.array(self.advance(f, rate)[0])

    def advance(self, couplings: Sequence[Sequence[float]] = (), rate: float = 1.0) -> tuple[list, list]:
        """``step`` under the sum of the couplings (lists of n floats, eq. 30); the new position and velocity."""
        self._y, self._v = _kernels.msd_step(self._coef, self._y, self._v, self._drive(self.x), *couplings)
        if rate > 0.0:
            self.x *= self.decay_ if rate == 1.0 else self.decay_**rate
            self._progress += rate
            self.n = int(self._progress)
        return self._y, self._v

    def lookahead(self, f_c: ArrayLike, steps: int = 1) -> Array:
        """Positions after ``steps`` periods under each coupling in ``f_c`` (..., n), state untouched.

        A constant coupling adds linearly to the free response (the MSD is linear, the forcing term
        depends on the phase only): y_k(f_C) = y_k(0) + G_k f_C with G_k the k-step response to a unit
        coupling, so the candidates cost one free run.  (The tick's compiled look-ahead,
        ``_kernels.lookahead``, takes these two terms.)
        """
        if not self.fitted_:
            self._require_fit()
        return np.array(self.free_response(steps)) + np.array(self.coupling_gain(steps)) * np.asarray(f_c, dtype=float)

    def free_response(self, steps: int = 1) -> list[float]:
        """Position after ``steps`` periods with no coupling, from the current state (untouched)."""
        y, v, x = self._y, self._v, self.x
        for k in range(steps):
            u = self._drive(x) if k == 0 else self._drives.get(x) or self._forcing_drive(x)
            y, v = _kernels.msd_step(self._coef, y, v, u)
            x *= self.decay_
        return y

    def coupling_gain(self, steps: int = 1) -> list[float]:
        """G_k (n floats): the position change after ``steps`` periods per unit constant coupling, from rest
        (cached per horizon)."""
        gain = self._gains.get(steps)
        if gain is None:
            n = len(self._kg)
            y, v, one = [0.0] * n, [0.0] * n, [1.0] * n
            for _ in range(steps):
                y, v = _kernels.msd_step(self._coef, y, v, one)
            gain = self._gains[steps] = y
        return gain

    def rollout(self, steps: int | None = None, f_c: ArrayLike | None = None) -> Array:
        """Positions over ``steps`` periods (default: the demonstration's length) from a reset copy."""
        self._require_fit()
        saved = (self.y, self.v, self.x, self.n, self._progress)
        self.reset()
        n = steps if steps is not None else round(self.tau_ / self.dt_s) + 1
        out = np.empty((n, self.y.size))
        out[0] = self.y
        for i in range(1, n):
            out[i] = self.step(f_c)
        self.y, self.v, self.x, self.n, self._progress = saved
        return out
