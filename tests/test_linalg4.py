"""Plain-float 4x4 solvers against numpy."""

from __future__ import annotations

import numpy as np
import pytest

from controlcore.linalg4 import lapack_solve, lapack_solve1, solve4, solve_spd4

RNG = np.random.default_rng(42)


@pytest.mark.parametrize("seed", range(20))
def test_solvers_match_numpy(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(4, 4))
    spd = a @ a.T + 0.1 * np.eye(4)
    r = rng.normal(size=4)
    assert np.allclose(solve4(a.tolist(), r.tolist()), np.linalg.solve(a, r), rtol=1e-10, atol=1e-12)
    assert np.allclose(solve_spd4(spd.tolist(), r.tolist()), np.linalg.solve(spd, r), rtol=1e-10, atol=1e-12)


def test_singular_and_indefinite_are_refused():
    with pytest.raises(ZeroDivisionError):
        solve4(np.zeros((4, 4)).tolist(), [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="positive definite"):
        solve_spd4(np.diag([1.0, 1.0, -1.0, 1.0]).tolist(), [1.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("seed", range(20))
def test_lapack_solves_are_numpys_to_the_bit(seed):
    rng = np.random.default_rng(seed)
    a, b, r = rng.normal(size=(4, 4)), rng.normal(size=(4, 4)), rng.normal(size=4)
    np.testing.assert_array_equal(lapack_solve(a, b.T), np.linalg.solve(a, b.T))
    np.testing.assert_array_equal(lapack_solve1(a.T, r.tolist()), np.linalg.solve(a.T, r))


def test_lapack_solve_refuses_a_singular_matrix_as_numpy_does():
    for solve, rhs in ((lapack_solve, np.eye(4)), (lapack_solve1, [1.0, 0.0, 0.0, 0.0])):
        with pytest.raises(np.linalg.LinAlgError, match="Singular matrix"):
            solve(np.zeros((4, 4)), rhs)
