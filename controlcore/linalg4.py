"""4x4 linear algebra in plain floats: below numpy's per-call overhead for the tick and the plant.

The solves with J_D are compiled (controlcore/_kernels.c: Gaussian elimination with partial pivoting, the
first largest |entry| of its column as pivot; ZeroDivisionError on a zero pivot): ``solve4_transposed``
(the gravity balance) and ``solve4_many`` (the look-ahead's candidates), beside forward kinematics'
Newton step inside the kernels.  numpy.linalg.solve costs about 6 µs a call on a 4x4 under its error
state, the kernels under 0.5 µs.  The Cholesky solver is unrolled: on 4x4, index loops cost more than the arithmetic.
"""

from __future__ import annotations

import math

from controlcore._kernels import solve4_many, solve4_transposed

__all__ = ["solve4_many", "solve4_transposed", "solve_spd4", "solve_spd4_upper"]


def solve_spd4(m: list, r: list) -> list:
    """Solve m x = r for a symmetric positive definite 4x4 m by an unrolled Cholesky factorisation.

    Only the upper triangle of m is read.  Raises ValueError if m is not positive definite.
    """
    (m00, m01, m02, m03), (_, m11, m12, m13), (_, _, m22, m23), (_, _, _, m33) = m
    r0, r1, r2, r3 = r
    return solve_spd4_upper(m00, m01, m02, m03, m11, m12, m13, m22, m23, m33, r0, r1, r2, r3)


def solve_spd4_upper(
    m00: float,
    m01: float,
    m02: float,
    m03: float,
    m11: float,
    m12: float,
    m13: float,
    m22: float,
    m23: float,
    m33: float,
    r0: float,
    r1: float,
    r2: float,
    r3: float,
) -> list:
    """solve_spd4 on the upper triangle and right-hand side as floats (the plant: no lists to build)."""
    if m00 <= 0.0:
        raise ValueError("matrix is not positive definite")
    l00 = math.sqrt(m00)
    l10, l20, l30 = m01 / l00, m02 / l00, m03 / l00
    d1 = m11 - l10 * l10
    if d1 <= 0.0:
        raise ValueError("matrix is not positive definite")
    l11 = math.sqrt(d1)
    l21, l31 = (m12 - l20 * l10) / l11, (m13 - l30 * l10) / l11
    d2 = m22 - l20 * l20 - l21 * l21
    if d2 <= 0.0:
        raise ValueError("matrix is not positive definite")
    l22 = math.sqrt(d2)
    l32 = (m23 - l30 * l20 - l31 * l21) / l22
    d3 = m33 - l30 * l30 - l31 * l31 - l32 * l32
    if d3 <= 0.0:
        raise ValueError("matrix is not positive definite")
    l33 = math.sqrt(d3)
    z0 = r0 / l00
    z1 = (r1 - l10 * z0) / l11
    z2 = (r2 - l20 * z0 - l21 * z1) / l22
    z3 = (r3 - l30 * z0 - l31 * z1 - l32 * z2) / l33
    x3 = z3 / l33
    x2 = (z2 - l32 * x3) / l22
    x1 = (z1 - l21 * x2 - l31 * x3) / l11
    x0 = (z0 - l10 * x1 - l20 * x2 - l30 * x3) / l00
    return [x0, x1, x2, x3]
