"""4x4 linear algebra in plain floats: below numpy's per-call overhead for the tick and the plant.

Both solvers are unrolled: on 4x4, index loops cost more than the arithmetic.  Where a result must keep
LAPACK's bits (the controller's solves with J_D), ``lapack_solve`` and ``lapack_solve1`` are
numpy.linalg.solve's own gufuncs under its error state, without its per-call argument checks and casts
(two thirds of its cost on a 4x4).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.linalg import LinAlgError, _umath_linalg

__all__ = ["lapack_solve", "lapack_solve1", "solve4", "solve_spd4", "solve_spd4_upper"]


def _singular(err: str, flag: int) -> None:
    raise LinAlgError("Singular matrix")


# numpy.linalg.solve's error state: LinAlgError when gesv finds a zero pivot, nothing else reported
_SOLVE_ERRSTATE = {"call": _singular, "invalid": "call", "over": "ignore", "divide": "ignore", "under": "ignore"}

# a (4, 4) x = b (4, k) for float64 arrays (or lists): numpy.linalg.solve(a, b), the same gesv call
lapack_solve = np.errstate(**_SOLVE_ERRSTATE)(_umath_linalg.solve)
# a (4, 4) x = b (4,): numpy.linalg.solve(a, b) for a 1-d b
lapack_solve1 = np.errstate(**_SOLVE_ERRSTATE)(_umath_linalg.solve1)


def solve4(m: list, r: list) -> list:
    """Solve m x = r for a 4x4 system by Gaussian elimination with partial pivoting (plain floats).

    The pivot is the first largest |entry| of its column; raises ZeroDivisionError when it is exactly 0.
    """
    (a0, a1, a2, a3), (b0, b1, b2, b3), (c0, c1, c2, c3), (d0, d1, d2, d3) = m
    ra, rb, rc, rd = r
    # column 0: the pivot row swapped into row a, then eliminated from rows b, c, d (with the rhs)
    p, best = 0, abs(a0)
    if abs(b0) > best:
        p, best = 1, abs(b0)
    if abs(c0) > best:
        p, best = 2, abs(c0)
    if abs(d0) > best:
        p, best = 3, abs(d0)
    if best == 0.0:
        raise ZeroDivisionError
    if p == 1:
        a0, a1, a2, a3, ra, b0, b1, b2, b3, rb = b0, b1, b2, b3, rb, a0, a1, a2, a3, ra
    elif p == 2:
        a0, a1, a2, a3, ra, c0, c1, c2, c3, rc = c0, c1, c2, c3, rc, a0, a1, a2, a3, ra
    elif p == 3:
        a0, a1, a2, a3, ra, d0, d1, d2, d3, rd = d0, d1, d2, d3, rd, a0, a1, a2, a3, ra
    inv = 1.0 / a0
    f = b0 * inv
    b1, b2, b3, rb = b1 - f * a1, b2 - f * a2, b3 - f * a3, rb - f * ra
    f = c0 * inv
    c1, c2, c3, rc = c1 - f * a1, c2 - f * a2, c3 - f * a3, rc - f * ra
    f = d0 * inv
    d1, d2, d3, rd = d1 - f * a1, d2 - f * a2, d3 - f * a3, rd - f * ra
    # column 1 on rows b, c, d
    p, best = 1, abs(b1)
    if abs(c1) > best:
        p, best = 2, abs(c1)
    if abs(d1) > best:
        p, best = 3, abs(d1)
    if best == 0.0:
        raise ZeroDivisionError
    if p == 2:
        b1, b2, b3, rb, c1, c2, c3, rc = c1, c2, c3, rc, b1, b2, b3, rb
    elif p == 3:
        b1, b2, b3, rb, d1, d2, d3, rd = d1, d2, d3, rd, b1, b2, b3, rb
    inv = 1.0 / b1
    f = c1 * inv
    c2, c3, rc = c2 - f * b2, c3 - f * b3, rc - f * rb
    f = d1 * inv
    d2, d3, rd = d2 - f * b2, d3 - f * b3, rd - f * rb
    # column 2 on rows c, d; then column 3
    if abs(d2) > abs(c2):
        c2, c3, rc, d2, d3, rd = d2, d3, rd, c2, c3, rc
    if c2 == 0.0:
        raise ZeroDivisionError
    f = d2 * (1.0 / c2)
    d3, rd = d3 - f * c3, rd - f * rc
    if d3 == 0.0:
        raise ZeroDivisionError
    x3 = rd / d3
    x2 = (rc - c3 * x3) / c2
    x1 = (rb - b2 * x2 - b3 * x3) / b1
    x0 = (ra - a1 * x1 - a2 * x2 - a3 * x3) / a0
    return [x0, x1, x2, x3]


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
