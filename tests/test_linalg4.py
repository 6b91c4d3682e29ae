"""Plain-float 4x4 solvers (compiled and unrolled) against numpy."""

from __future__ import annotations

import numpy as np
import pytest

from controlcore.linalg4 import solve4_many, solve4_transposed, solve_spd4

RNG = np.random.default_rng(42)


@pytest.mark.parametrize("seed", range(20))
def test_solvers_match_numpy(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(4, 4))
    spd = a @ a.T + 0.1 * np.eye(4)
    r = rng.normal(size=4)
    assert np.allclose(solve4_many(a.tolist(), [r.tolist()])[0], np.linalg.solve(a, r), rtol=1e-10, atol=1e-12)
    assert np.allclose(solve_spd4(spd.tolist(), r.tolist()), np.linalg.solve(spd, r), rtol=1e-10, atol=1e-12)


def test_singular_and_indefinite_are_refused():
    with pytest.raises(ZeroDivisionError):
        solve4_many(np.zeros((4, 4)).tolist(), [[1.0, 0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="positive definite"):
        solve_spd4(np.diag([1.0, 1.0, -1.0, 1.0]).tolist(), [1.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("seed", range(20))
def test_transposed_and_many_right_hand_sides_match_numpy(seed):
    rng = np.random.default_rng(seed)
    a, b, r = rng.normal(size=(4, 4)), rng.normal(size=(4, 4)), rng.normal(size=4)
    assert np.allclose(solve4_transposed(a.tolist(), r.tolist()), np.linalg.solve(a.T, r), rtol=1e-10, atol=1e-12)
    want = np.linalg.solve(a, b.T).T  # row k solves a x = b[k]
    assert np.allclose(solve4_many(a.tolist(), b.tolist()), want, rtol=1e-10, atol=1e-12)
    assert solve4_many(a.tolist(), b.tolist())[2] == solve4_many(a.tolist(), [b[2].tolist()])[0]


def test_singular_systems_are_refused_by_every_form():
    for call in (
        lambda: solve4_transposed(np.zeros((4, 4)).tolist(), [1.0, 0.0, 0.0, 0.0]),
        lambda: solve4_many(np.zeros((4, 4)).tolist(), [[1.0, 0.0, 0.0, 0.0]]),
    ):
        with pytest.raises(ZeroDivisionError):
            call()
