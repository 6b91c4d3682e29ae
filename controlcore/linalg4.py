"""4x4 linear algebra in plain floats: below numpy's per-call overhead for the tick and the plant."""

from __future__ import annotations

import math

__all__ = ["solve4", "solve_spd4"]


def solve4(m: list, r: list) -> list:
    """Solve m x = r for a 4x4 system by Gaussian elimination with partial pivoting (plain floats)."""
    a = [m[0] + [r[0]], m[1] + [r[1]], m[2] + [r[2]], m[3] + [r[3]]]
    for c in range(4):
        p, best = c, abs(a[c][c])
        for k in range(c + 1, 4):
            v = abs(a[k][c])
            if v > best:
                p, best = k, v
        if best == 0.0:
            raise ZeroDivisionError
        if p != c:
            a[c], a[p] = a[p], a[c]
        piv = a[c]
        inv = 1.0 / piv[c]
        for k in range(c + 1, 4):
            rk = a[k]
            f = rk[c] * inv
            for j in range(c + 1, 5):
                rk[j] -= f * piv[j]
    x3 = a[3][4] / a[3][3]
    x2 = (a[2][4] - a[2][3] * x3) / a[2][2]
    x1 = (a[1][4] - a[1][2] * x2 - a[1][3] * x3) / a[1][1]
    x0 = (a[0][4] - a[0][1] * x1 - a[0][2] * x2 - a[0][3] * x3) / a[0][0]
    return [x0, x1, x2, x3]


def solve_spd4(m: list, r: list) -> list:
    """Solve m x = r for a symmetric positive definite 4x4 m by an unrolled Cholesky factorisation.

    Only the upper triangle of m is read.  Raises ValueError if m is not positive definite.
    """
    (m00, m01, m02, m03), (_, m11, m12, m13), (_, _, m22, m23), (_, _, _, m33) = m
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
    z0 = r[0] / l00
    z1 = (r[1] - l10 * z0) / l11
    z2 = (r[2] - l20 * z0 - l21 * z1) / l22
    z3 = (r[3] - l30 * z0 - l31 * z1 - l32 * z2) / l33
    x3 = z3 / l33
    x2 = (z2 - l32 * x3) / l22
    x1 = (z1 - l21 * x2 - l31 * x3) / l11
    x0 = (z0 - l10 * x1 - l20 * x2 - l30 * x3) / l00
    return [x0, x1, x2, x3]
