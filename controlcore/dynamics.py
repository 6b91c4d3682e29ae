"""Rigid-body model of the mobile platform in the 4 pose coordinates, and wrench maps.

Generalized forces ``W`` are conjugate to ``y = (xm, zm, theta, psi)``: ``W . y_dot`` is power, so
``W = (f_x [N], f_z [N], m . e_y [N·m], m . n [N·m])`` for a wrench (f; m about Om) in {F}, with
``n = (sin theta, 0, cos theta)`` the platform normal (kinematics.md sec. 5-6).  The RPU limb reacts
the remaining two components (f_y and the couple along e_y x n).  Actuator forces tau [N] map to
``W = J_D^T tau`` by virtual power, since ``q_dot = J_D y_dot``.

The same model serves the plant (drivers/sim) and the controller's gravity term; each holds its own
``BodyParams`` instance, so a controller can run on a mis-identified model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "GRAVITY_M_S2",
    "BodyParams",
    "body_terms_floats",
    "gravity_force",
    "gravity_force_floats",
    "mass_matrix",
    "platform_wrench_to_pose",
    "platform_wrench_to_pose_floats",
    "pose_to_platform_wrench",
    "pose_to_platform_wrench_floats",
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
    """W_g(y): the generalized force of gravity on the body [N, N, N·m, N·m].

    W_g = A^T (0, 0, -m g) with A = d p_G / dy: only A's z row matters, (0, 1, -r_x, n_x r_y) with
    r = R c the CoM offset in {F} (see _com_jacobians).
    """
    return np.array(gravity_force_floats(float(y[2]), float(y[3]), body))  # type: ignore[index]


def gravity_force_floats(theta: float, psi: float, body: BodyParams) -> list[float]:
    """gravity_force at (theta, psi) as a plain list (the tick's PD+G)."""
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    cx, cy, cz = body.com_m
    rx = ct * cp * cx - ct * sp * cy + st * cz
    ry = sp * cx + cp * cy
    mg = body.mass_kg * GRAVITY_M_S2
    return [0.0, -mg, mg * rx, -mg * st * ry]


def body_terms_floats(theta: float, psi: float, body: BodyParams) -> tuple[list[float], list[float]]:
    """M_y (16 floats, by rows) and W_g (4 floats) at (theta, psi), in plain floats (the plant's path).

    The same model as mass_matrix and gravity_force (equal to about 1e-16 relative), written out: with
    the columns of A = d p_G / dy being e_x, e_z, (r_z, 0, -r_x) and (-n_z r_y, n_z r_x - n_x r_z, n_x r_y),
    and omega = theta_dot e_y + psi_dot n, the rotational part B^T R I R^T B has only three non-zero
    terms: e_y^T R I R^T e_y = I_x sin^2 psi + I_y cos^2 psi, n^T R I R^T n = I_z (n = R e_z), and
    e_y^T R I R^T n = I_z (R^T e_y)_z = 0.
    """
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    cx, cy, cz = body.com_m
    ix, iy, iz = body.inertia_kg_m2
    m = body.mass_kg
    # r = R c, as gravity_force computes it
    rx = ct * cp * cx - ct * sp * cy + st * cz
    ry = sp * cx + cp * cy
    rz = -st * cp * cx + st * sp * cy + ct * cz
    nx, nz = st, ct
    a32 = nz * rx - nx * rz
    m02, m03 = m * rz, -m * nz * ry
    m12, m13 = -m * rx, m * nx * ry
    m22 = m * (rz * rz + rx * rx) + ix * sp * sp + iy * cp * cp
    m23 = -m * ry * (rz * nz + rx * nx)
    m33 = m * (nz * nz * ry * ry + a32 * a32 + nx * nx * ry * ry) + iz
    mg = m * GRAVITY_M_S2
    return (
        [m, 0.0, m02, m03, 0.0, m, m12, m13, m02, m12, m22, m23, m03, m13, m23, m33],
        [0.0, -mg, mg * rx, -mg * st * ry],
    )


def platform_wrench_to_pose(wrench_m: ArrayLike, y: ArrayLike) -> Array:
    """A wrench (f [N]; m [N·m] about Om) in the platform frame {M} -> generalized force W (4,).

    W = (f_x, f_z, m . e_y, m . n) of the wrench rotated into {F}; n = R e_z.
    """
    w = np.asarray(wrench_m, dtype=float).tolist()  # Python floats, as float(v)
    return np.array(platform_wrench_to_pose_floats(w, float(y[2]), float(y[3])))  # type: ignore[index]


def platform_wrench_to_pose_floats(wrench_m: list[float], theta: float, psi: float) -> list[float]:
    """platform_wrench_to_pose of a wrench given as 6 plain floats, at (theta, psi) (the tick's path)."""
    fx, fy, fz, mx, my, mz = wrench_m
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    # rows of R = Ry(theta) Rz(psi) (kinematics.md sec. 2.2); n . R m = (R^T n) . m = e_z . m
    return [
        ct * cp * fx - ct * sp * fy + st * fz,
        -st * cp * fx + st * sp * fy + ct * fz,
        sp * mx + cp * my,
        mz,
    ]


def pose_to_platform_wrench(force: ArrayLike, y: ArrayLike) -> Array:
    """Generalized force W (4,) -> the wrench (f; m about Om) in {M} with no constraint components."""
    w = np.asarray(force, dtype=float)
    yy = np.asarray(y, dtype=float)
    rot = rotation(yy[2], yy[3])
    f = np.array([w[0], 0.0, w[1]])
    m = w[2] * np.array([0.0, 1.0, 0.0]) + w[3] * rot[:, 2]
    return np.concatenate((rot.T @ f, rot.T @ m))


def pose_to_platform_wrench_floats(force: list[float], y: list[float]) -> list[float]:
    """pose_to_platform_wrench in plain floats (the simulated F/T sensor's path), equal to about 1e-16.

    With f = (W_0, 0, W_1) and m = (W_3 n_x, W_2, W_3 n_z) in {F}, the wrench is (R^T f; R^T m).
    """
    w0, w1, w2, w3 = force
    th, ps = y[2], y[3]
    ct, st, cp, sp = math.cos(th), math.sin(th), math.cos(ps), math.sin(ps)
    # R = [[ct cp, -ct sp, st], [sp, cp, 0], [-st cp, st sp, ct]]; n = (st, 0, ct)
    mx, mz = w3 * st, w3 * ct
    return [
        ct * cp * w0 - st * cp * w1,
        -ct * sp * w0 + st * sp * w1,
        st * w0 + ct * w1,
        ct * cp * mx + sp * w2 - st * cp * mz,
        -ct * sp * mx + cp * w2 + st * sp * mz,
        st * mx + ct * mz,
    ]
