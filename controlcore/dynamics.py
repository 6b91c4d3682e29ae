"""Rigid-body model of the mobile platform in the 4 pose coordinates, and wrench maps.

Generalized forces ``W`` are conjugate to ``y = (xm, zm, theta, psi)``: ``W . y_dot`` is power, so
``W = (f_x [N], f_z [N], m . e_y [N·m], m . n [N·m])`` for a wrench (f; m about Om) in {F}, with
``n = (sin theta, 0, cos theta)`` the platform normal (kinematics.md sec. 5-6).  The RPU limb reacts
the remaining two components (f_y and the couple along e_y x n).  Actuator forces tau [N] map to
``W = J_D^T tau`` by virtual power, since ``q_dot = J_D y_dot``.

The same model serves the plant (drivers/sim) and the controller's gravity term; each holds its own
``BodyParams`` instance, so a controller can run on a mis-identified model.  The functions here are
the numpy reference; the tick and the plant use their compiled form (controlcore/_kernels.c: body_terms,
force_error, pose_to_wrench, pdg), which tests/test_kernels.py holds to them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "GRAVITY_M_S2",
    "BodyParams",
    "gravity_force",
    "mass_matrix",
    "platform_wrench_to_pose",
    "pose_to_platform_wrench",
    "rotation",
]

Array = NDArray[np.float64]

# Gravity along -z of {F}: the fixed platform lies on the floor and z points up to the mobile platform.
GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class BodyParams:
    """Mass properties of platform + F/T sensor + boot + the patient's shank and foot.

    Defaults are engineering estimates (no identified model of this robot was available): an aluminium
    platform with sensor and boot of about 6 kg plus a shank-and-foot share of about 4 kg (about 6 % of a
    75 kg adult, anthropometric tables), centre of mass 60 mm above Om along the platform normal.
    """

    mass_kg: float = 10.0
    com_m: tuple[float, float, float] = (0.0, 0.0, 0.06)  # in {M}
    inertia_kg_m2: tuple[float, float, float] = (0.25, 0.30, 0.15)  # principal, about the CoM, {M} axes

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mass_kg) and self.mass_kg > 0.0):
            raise ValueError("mass_kg must be a positive mass in kg")
        if len(self.com_m) != 3 or not all(math.isfinite(c) for c in self.com_m):
            raise ValueError("com_m must be 3 finite coordinates in m")
        if len(self.inertia_kg_m2) != 3 or not all(i > 0.0 for i in self.inertia_kg_m2):
            raise ValueError("inertia_kg_m2 must be 3 positive principal inertias in kg·m^2")

    @cached_property
    def _scalars(self) -> tuple[float, ...]:
        """(mass, CoM x3, inertias x3), the compiled kernels' form of the body."""
        return (float(self.mass_kg), *map(float, self.com_m), *map(float, self.inertia_kg_m2))


def rotation(theta: float, psi: float) -> Array:
    """R = Ry(theta) Rz(psi), {M} -> {F} (kinematics.md sec. 2.2)."""
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return np.array([[ct * cp, -ct * sp, st], [sp, cp, 0.0], [-st * cp, st * sp, ct]])


def _com_jacobians(y: Array, body: BodyParams) -> tuple[Array, Array, Array]:
    """A = d p_G / dy (3, 4), B = d omega / d y_dot (3, 4), and R."""
    rot = rotation(y[2], y[3])
    rx, ry, rz = rot @ np.asarray(body.com_m)
    nx, _, nz = rot[:, 2]
    # columns: v_G = v_Om + omega x r_c with omega = theta_dot e_y + psi_dot n
    a = np.array(
        [
            [1.0, 0.0, rz, -nz * ry],
            [0.0, 0.0, 0.0, nz * rx - nx * rz],
            [0.0, 1.0, -rx, nx * ry],
        ]
    )
    b = np.array([[0.0, 0.0, 0.0, nx], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, nz]])
    return a, b, rot


def mass_matrix(y: ArrayLike, body: BodyParams) -> Array:
    """M_y(y) [kg, kg·m, kg·m^2], (4, 4), from T = 1/2 m |v_G|^2 + 1/2 omega^T I omega."""
    a, b, rot = _com_jacobians(np.asarray(y, dtype=float), body)
    inertia_f = rot @ np.diag(body.inertia_kg_m2) @ rot.T
    return body.mass_kg * a.T @ a + b.T @ inertia_f @ b


def gravity_force(y: ArrayLike, body: BodyParams) -> Array:
    """W_g(y): the generalized force of gravity on the body [N, N, N·m, N·m], W_g = A^T (0, 0, -m g)."""
    a, _, _ = _com_jacobians(np.asarray(y, dtype=float), body)
    return a.T @ np.array([0.0, 0.0, -body.mass_kg * GRAVITY_M_S2])


def platform_wrench_to_pose(wrench_m: ArrayLike, y: ArrayLike) -> Array:
    """A wrench (f [N]; m [N·m] about Om) in the platform frame {M} -> generalized force W (4,).

    W = (f_x, f_z, m . e_y, m . n) of the wrench rotated into {F}; n = R e_z.
    """
    w = np.asarray(wrench_m, dtype=float)
    yy = np.asarray(y, dtype=float)
    rot = rotation(yy[2], yy[3])
    f, m = rot @ w[:3], rot @ w[3:]
    return np.array([f[0], f[2], m[1], m @ rot[:, 2]])


def pose_to_platform_wrench(force: ArrayLike, y: ArrayLike) -> Array:
    """Generalized force W (4,) -> the wrench (f; m about Om) in {M} with no constraint components."""
    w = np.asarray(force, dtype=float)
    yy = np.asarray(y, dtype=float)
    rot = rotation(yy[2], yy[3])
    f = np.array([w[0], 0.0, w[1]])
    m = w[2] * np.array([0.0, 1.0, 0.0]) + w[3] * rot[:, 2]
    return np.concatenate((rot.T @ f, rot.T @ m))
