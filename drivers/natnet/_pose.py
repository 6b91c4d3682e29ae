"""NatNet pose conversion: the tracked rigid body's pose in the mocap world {W} -> the platform pose.

``MocapTransform`` gives y = (xm, zm, theta, psi) [m, m, rad, rad] of shared/spec/kinematics.md §2, with
the residuals of the planar model; the frames and equations are in the ``drivers.natnet`` docstring.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.natnet._wire import NatNetConfigError

Array = NDArray[np.float64]


def quaternion_to_matrix(q_xyzw: Sequence[float]) -> Array:
    """Rotation matrix of a quaternion in wire order (x, y, z, w), normalised first.

    Raises
    ------
    ValueError
        Not finite, or a norm not within 1 % of 1 (not a rotation as streamed).
    """
    x, y, z, w = (float(v) for v in q_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not (math.isfinite(n) and abs(n - 1.0) < 1e-2):
        raise ValueError(f"quaternion {q_xyzw} has norm {n}, not 1")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def platform_rotation(theta: float, psi: float) -> Array:
    """R = Ry(theta) Rz(psi) of the mobile platform in {F} (kinematics.md §2.2), angles in rad."""
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return np.array([[ct * cp, -ct * sp, st], [sp, cp, 0.0], [-st * cp, st * sp, ct]])


@dataclass(frozen=True)
class PlatformPose:
    """The platform pose from one rigid-body record, with the residuals of the planar model."""

    y: Array
    """(xm, zm, theta, psi) [m, m, rad, rad]."""
    om_f_m: Array
    """Om in {F} [m]; its y component is ``residual_y_m``."""
    r_fm: Array
    """R_FM, shape (3, 3)."""
    residual_y_m: float
    """y coordinate of Om in {F} [m] (0 on the ideal robot)."""
    residual_rotation_rad: float
    """Angle of Ry(theta) Rz(psi)^T R_FM [rad]: the rotation outside the robot's 2-DOF family."""


def _rotation(value: ArrayLike, name: str) -> Array:
    r = np.asarray(value, dtype=float)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise NatNetConfigError(f"{name} must be a finite 3x3 rotation matrix")
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0.0:
        raise NatNetConfigError(f"{name} must be a proper rotation (orthonormal within 1e-6, det +1)")
    return r


def _vector3(value: ArrayLike, name: str) -> Array:
    v = np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise NatNetConfigError(f"{name} must be 3 finite numbers [m]")
    return v


@dataclass(frozen=True)
class MocapTransform:
    """Rigid-body pose in the mocap world {W} -> platform pose y (``drivers.natnet`` docstring for the equations).

    Attributes
    ----------
    r_fw : (3, 3) ndarray
        Rotation of {W} in {F}: p_F = r_fw (s p_W) + t_fw_m.
    t_fw_m : (3,) ndarray
        Origin of {W} in {F} [m].
    units_to_m : float
        s, metres per scene unit (1.0: Motive streams metres by default).
    r_mb : (3, 3) ndarray
        Orientation of the rigid body frame {B} in {M}.
    pivot_to_om_m : (3,) ndarray
        d_M, from the rigid body's pivot to Om, in {M} [m].
    """

    r_fw: Array = field(default_factory=lambda: np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]))
    t_fw_m: Array = field(default_factory=lambda: np.zeros(3))
    units_to_m: float = 1.0
    r_mb: Array = field(default_factory=lambda: np.eye(3))
    pivot_to_om_m: Array = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "r_fw", _rotation(self.r_fw, "world_to_fixed_rotation"))
        object.__setattr__(self, "t_fw_m", _vector3(self.t_fw_m, "world_to_fixed_translation_m"))
        object.__setattr__(self, "r_mb", _rotation(self.r_mb, "body_in_mobile_rotation"))
        object.__setattr__(self, "pivot_to_om_m", _vector3(self.pivot_to_om_m, "pivot_to_om_m"))
        u = self.units_to_m
        if not (isinstance(u, int | float) and not isinstance(u, bool) and u > 0 and math.isfinite(u)):
            raise NatNetConfigError("units_to_m must be a positive scale in m per scene unit")

    def convert(self, position: Sequence[float], quaternion_xyzw: Sequence[float]) -> PlatformPose:
        """The platform pose of a rigid body at ``position`` [scene units] with ``quaternion_xyzw`` in {W}.

        Raises
        ------
        ValueError
            A non-finite position or a quaternion that is not a unit quaternion.
        """
        p_w = np.asarray(position, dtype=float)
        if p_w.shape != (3,) or not np.all(np.isfinite(p_w)):
            raise ValueError(f"rigid body position {position} is not 3 finite numbers")
        r_fm = self.r_fw @ quaternion_to_matrix(quaternion_xyzw) @ self.r_mb.T
        om = self.r_fw @ (self.units_to_m * p_w) + self.t_fw_m + r_fm @ self.pivot_to_om_m
        theta = math.atan2(r_fm[0, 2], r_fm[2, 2])
        psi = math.atan2(r_fm[1, 0], r_fm[1, 1])
        e = platform_rotation(theta, psi).T @ r_fm
        s = 0.5 * math.sqrt((e[2, 1] - e[1, 2]) ** 2 + (e[0, 2] - e[2, 0]) ** 2 + (e[1, 0] - e[0, 1]) ** 2)
        residual = math.atan2(s, 0.5 * (e[0, 0] + e[1, 1] + e[2, 2] - 1.0))
        y = np.array([om[0], om[2], theta, psi])
        return PlatformPose(y, om, r_fm, float(om[1]), residual)
