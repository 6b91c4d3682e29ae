"""The force reference on the DMP's phase (paper sec. IV, eqs. 13-14).

A force table F_d (T, 4) [N, N, N·m, N·m], row by row with the position demonstration, is encoded by a
Gaussian kernel approximator on the same phase x as the position DMP (eq. 13), so that force and position
stay synchronised whatever happens to the phase.  The admittance error is e_F = F_ref - F_meas (eq. 14).

Sign convention, a decision the paper leaves implicit: F_ref and F_meas are the wrench the *robot* exerts
on the patient.  The F/T sensor reads the patient's wrench on the platform, so F_meas = -reading; with a
zero reference, a patient pushing +psi gives e_F > 0 and the admittance yields towards +psi.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore.dmp import PhaseBasis

__all__ = ["ForceProfile", "admittance_error"]

Array = NDArray[np.float64]


class ForceProfile:
    """GKA of a force table on a DMP's phase basis; ``reference(x)`` is F_ref(x) of eq. 13."""

    def __init__(self, basis: PhaseBasis) -> None:
        self.basis = basis
        self.weights_: Array | None = None

    def fit(self, table: ArrayLike) -> ForceProfile:
        f = np.asarray(table, dtype=float)
        rows = round(self.basis.tau_s / self.basis.dt_s) + 1
        if f.ndim != 2 or f.shape[0] != rows:
            raise ValueError(f"the force table must have one row per position row ({rows}), got shape {f.shape}")
        if not np.all(np.isfinite(f)):
            raise ValueError("the force table holds non-finite values")
        self.weights_ = self.basis.fit(f)
        self._zero = np.zeros(f.shape[1]) if not self.weights_.any() else None
        return self

    def reference(self, x: float) -> Array:
        if self.weights_ is None:
            raise RuntimeError("the force profile has not been fitted")
        if self._zero is not None:
            return self._zero  # an all-zero table (the lab's T2): nothing to evaluate
        return self.basis.evaluate(self.weights_, x)


def admittance_error(f_ref: ArrayLike, f_meas: ArrayLike) -> Array:
    """e_F = F_ref - F_meas (eq. 14), both the wrench the robot exerts on the patient, in pose coordinates."""
    return np.asarray(f_ref, dtype=float) - np.asarray(f_meas, dtype=float)
