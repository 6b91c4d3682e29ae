# Types of the compiled kernels (controlcore/_kernels.c); what each computes is said there.
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

# any sequence of floats works (a list is read fastest); a pose's four floats may come unpacked
Vec = Sequence[float] | NDArray[np.float64]
Rows = Sequence[Sequence[float]] | NDArray[np.float64]
Score = Callable[[list[list[float]]], tuple[Sequence[bool], Sequence[float]]]

def ik_jd(*y_and_g: float | tuple[float, ...]) -> tuple[list[float], list[list[float]]]: ...
def pose_indices(
    *y_and_g: float | tuple[float, ...],
) -> tuple[list[float], list[list[float]], float, list[float], float, int]: ...
def det(jd: Rows, /) -> float: ...
def fk_newton(
    q: Vec, y: Vec, qk: Vec, jd: Rows, det0: float, g: tuple[float, ...], tol_m: float, max_iter: int, /
) -> tuple[int, list[float], Any, Any, float, int]: ...  # IK and J_D at the solution, or None
def msd_step(
    coef: tuple[list[float], ...], y: Vec, v: Vec, u: Vec, /, *more: Vec
) -> tuple[list[float], list[float]]: ...
def matvec4(m: Rows, x: Vec, /) -> list[float]: ...
def force_error(f_ref: Vec, wrench: Vec, theta: float, psi: float, /) -> tuple[list[float], list[float]]: ...
def pose_to_wrench(w: Vec, theta: float, psi: float, /) -> list[float]: ...
def body_terms(theta: float, psi: float, body: tuple[float, ...], /) -> tuple[list[float], list[float]]: ...
def pdg(
    q_ref: Vec,
    qd_ref: Vec,
    q: Vec,
    q_prev: Vec,
    gains: tuple[float, ...],
    jd: Rows | None,
    theta: float,
    psi: float,
    body: tuple[float, ...] | None,
    /,
) -> list[float]: ...
def lookahead(
    candidates: Rows, q_free: Vec, gain: Vec, f_adm: Vec, q_lo: Vec, q_hi: Vec, q: Vec, y: Vec, jd: Rows,
    g: tuple[float, ...], /,
) -> tuple[list[bool], list[float]]: ...  # fmt: skip
def evader_step(
    int_omega: Vec, int_det: Vec, directions: Vec, force: Vec, e: tuple[float, float], e_prev: tuple[float, float],
    pair: tuple[int, int] | None, gains: tuple[float, ...], score: Score, /,
) -> tuple[list[float], list[float], list[float], list[float]]: ...  # fmt: skip
def plant_step(
    y: Vec, v: Vec, q: Vec, jd: Rows, tau: Vec, w_ext: Vec, m_y: Vec, w_g: Vec, q_lock: Vec | None,
    constants: tuple[float, ...], /,
) -> tuple[list[float], list[float], list[bool]]: ...  # fmt: skip
