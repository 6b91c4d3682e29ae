"""Kinematics of the UPV 3UPS+RPU knee-rehabilitation robot.

Conventions are those of ``shared/spec/kinematics.md`` (section numbers below refer to it):

* pose ``y = (xm, zm, theta, psi)`` in m, m, rad, rad; ``R = Ry(theta) Rz(psi)`` (sec. 2.2);
* actuated lengths ``q = (q13, q23, q33, q42)`` in m, full joint-centre distances (sec. 3.1);
* ``J_D = dq/dy`` of the unsquared lengths with ``J_I = I`` (paper eq. 15, sec. 5);
* screws ``(s; s0)`` referred to Om; twists ``(omega; v)``, wrenches ``(f; m)`` (sec. 6).

Every function takes a pose of shape ``(4,)`` or a table of shape ``(N, 4)`` (any leading shape works)
and returns arrays with the same leading shape: they are the readable reference.  ``evaluate_pose`` and
forward kinematics run one pose through the compiled kernels (controlcore/_kernels.c), which the tests
hold to the array functions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore import _kernels

__all__ = [
    "LAB_START_POSE",
    "OMEGA_PAIRS",
    "PAPER_GEOMETRY",
    "FKError",
    "FKResult",
    "FKTracker",
    "Geometry",
    "PoseIndices",
    "check_pose",
    "constraint_wrenches",
    "det_jd",
    "evaluate_pose",
    "forward_kinematics",
    "forward_kinematics_table",
    "inverse_kinematics",
    "jacobian",
    "joint_points",
    "limb_normal_angles",
    "limit_violations",
    "omega_angles",
    "omega_min",
    "ots",
    "ots_nullspace",
    "passive_angles",
    "pose_indices",
    "tws",
    "within_limits",
]

Array = NDArray[np.float64]

# Limb pairs of the six Omega_ij in the lab's order (12, 13, 14, 23, 24, 34), 0-based (sec. 8).
OMEGA_PAIRS: tuple[tuple[int, int], ...] = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
_PAIR_I = np.array([p[0] for p in OMEGA_PAIRS])
_PAIR_J = np.array([p[1] for p in OMEGA_PAIRS])

# The lab's de facto start pose (first sample of T1), the default cold-start guess of FK (sec. 4.2).
LAB_START_POSE = (0.038310, 0.640040, 0.114319, 0.063530)


@dataclass(frozen=True)
class Geometry:
    """The 11 geometric parameters (sec. 1) plus actuator and passive-joint limits (secs. 3.2, 10).

    Lengths in m, angles in rad.  The defaults are the seed paper's configuration (the lab's "CF1").
    """

    r1: float = 0.4
    r2: float = 0.4
    r3: float = 0.4
    d_s: float = 0.15
    beta_fd: float = math.radians(90.0)
    beta_fi: float = math.radians(45.0)
    rm1: float = 0.3
    rm2: float = 0.3
    rm3: float = 0.3
    beta_md: float = math.radians(50.0)
    beta_mi: float = math.radians(90.0)
    q_min: tuple[float, float, float, float] = (0.6537, 0.6474, 0.6502, 0.549)
    q_max: tuple[float, float, float, float] = (0.9337, 0.9274, 0.9302, 0.829)
    spherical_limit_rad: float = math.radians(38.0)
    universal_limit_rad: float = math.radians(90.0)

    def __post_init__(self) -> None:
        for name in ("r1", "r2", "r3", "d_s", "beta_fd", "beta_fi", "rm1", "rm2", "rm3", "beta_md", "beta_mi"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"geometry parameter {name} must be finite, got {value!r}")
        for name in ("r1", "r2", "r3", "rm1", "rm2", "rm3"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"geometry parameter {name} must be a positive length in m")
        if len(self.q_min) != 4 or len(self.q_max) != 4:
            raise ValueError("q_min and q_max must each hold 4 lengths in m")
        for i, (lo, hi) in enumerate(zip(self.q_min, self.q_max, strict=True)):
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
                raise ValueError(f"actuator {i + 1} range must satisfy 0 < q_min < q_max, got [{lo}, {hi}]")

    @classmethod
    def from_vector(cls, params: ArrayLike, **limits: Any) -> Geometry:
        """Build from the lab's 11-vector (R1, R2, R3, d_s, beta_FD, beta_FI, Rm1, Rm2, Rm3, beta_MD, beta_MI)."""
        p = np.asarray(params, dtype=float).ravel()
        if p.shape != (11,):
            raise ValueError(f"a geometry vector has 11 parameters, got {p.size}")
        r1, r2, r3, d_s, beta_fd, beta_fi, rm1, rm2, rm3, beta_md, beta_mi = map(float, p)
        return cls(r1, r2, r3, d_s, beta_fd, beta_fi, rm1, rm2, rm3, beta_md, beta_mi, **limits)

    @cached_property
    def base_points(self) -> Array:
        """A0, B0, C0, D0 in {F} [m], shape (4, 3) (sec. 2.1)."""
        return np.array(
            [
                [-self.r1, 0.0, 0.0],
                [self.r2 * math.cos(self.beta_fd), self.r2 * math.sin(self.beta_fd), 0.0],
                [self.r3 * math.cos(self.beta_fi), -self.r3 * math.sin(self.beta_fi), 0.0],
                [self.d_s, 0.0, 0.0],
            ]
        )

    @cached_property
    def platform_points(self) -> Array:
        """a1, b1, c1 in {M} [m], shape (3, 2): the (x, y) of each anchor, z_M = 0 (sec. 2.2)."""
        return np.array(
            [
                [-self.rm1, 0.0],
                [self.rm2 * math.cos(self.beta_md), self.rm2 * math.sin(self.beta_md)],
                [self.rm3 * math.cos(self.beta_mi), -self.rm3 * math.sin(self.beta_mi)],
            ]
        )

    @cached_property
    def q_min_array(self) -> Array:
        return np.array(self.q_min)

    @cached_property
    def q_max_array(self) -> Array:
        return np.array(self.q_max)

    @cached_property
    def _scalars(self) -> tuple[float, ...]:
        # The scalar fast path's anchors without their structural zeros (every z, A0's y and a1's y),
        # which it leaves out of the arithmetic.
        (ax, _, _), (bx, by, _), (cx, cy, _) = self.base_points[:3].tolist()
        (pax, _), (pbx, pby), (pcx, pcy) = self.platform_points.tolist()
        return (ax, bx, by, cx, cy, self.d_s, pax, pbx, pby, pcx, pcy)


PAPER_GEOMETRY: Geometry = Geometry()


class FKError(ValueError):
    """Forward kinematics did not converge, or converged into another assembly mode."""


@dataclass(frozen=True)
class FKResult:
    y: Array
    iterations: int
    det_jd: float


@dataclass(slots=True)
class PoseIndices:
    """Everything the controller needs at one pose (scalar fast path).

    Built on every tick, so not frozen: a frozen dataclass's __init__ sets each field through
    object.__setattr__, at three times the cost.
    """

    q: Array  # (4,) m
    jd: Array  # (4, 4) J_D = dq/dy
    det_jd: float  # m^2/rad^2
    omega_deg: Array  # (6,) folded into [0, 90] deg, pair order 12 13 14 23 24 34
    omega_min_deg: float
    pair: tuple[int, int]  # 0-based limbs of Omega_min


def _as_poses(y: ArrayLike) -> Array:
    arr = np.asarray(y, dtype=float)
    if arr.shape[-1:] != (4,):
        raise ValueError(f"a pose has 4 coordinates (xm, zm, theta, psi), got shape {arr.shape}")
    return arr


def _limb_geometry(y: Array, geom: Geometry) -> tuple[Array, Array, Array, Array]:
    """Platform anchor offsets r = R p (..., 3, 3), limb vectors d = P1 - P0 (..., 4, 3), n (..., 3), theta."""
    xm, zm, th, ps = y[..., 0], y[..., 1], y[..., 2], y[..., 3]
    ct, st = np.cos(th)[..., None], np.sin(th)[..., None]
    cp, sp = np.cos(ps)[..., None], np.sin(ps)[..., None]
    ax, ay = geom.platform_points[:, 0], geom.platform_points[:, 1]
    u = ax * cp - ay * sp
    w = ax * sp + ay * cp
    r = np.stack((u * ct, w, -u * st), axis=-1)
    om = np.stack((xm, np.zeros_like(xm), zm), axis=-1)
    d = np.empty(y.shape[:-1] + (4, 3))
    d[..., :3, :] = om[..., None, :] + r - geom.base_points[:3]
    d[..., 3, :] = om - geom.base_points[3]
    n = np.concatenate((st, np.zeros_like(st), ct), axis=-1)
    return r, d, n, th


def check_pose(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> None:
    """Raise ValueError, in one sentence, when y is not a pose this robot can be assembled in.

    The closed-form IK is a distance, so it is real for any finite pose; what fails is a platform on or
    below the fixed base, a tilt or spin of 90 deg or more, or a limb of zero length (no J_D there).
    """
    arr = np.asarray(y, dtype=float)
    if arr.shape != (4,):
        raise ValueError(f"a pose has 4 coordinates (xm, zm, theta, psi), got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("pose coordinates must be finite numbers")
    if arr[1] <= 0.0:
        raise ValueError(f"pose has no inverse kinematics: zm = {arr[1]} m puts the platform on or below the base")
    for name, v in (("theta", arr[2]), ("psi", arr[3])):
        if abs(v) >= math.pi / 2:
            raise ValueError(f"pose has no inverse kinematics: |{name}| = {abs(v):.3f} rad reaches 90 deg")
    q = inverse_kinematics(arr, geom)
    if q.min() < 1e-6:
        raise ValueError(f"pose has no inverse kinematics: limb {int(np.argmin(q)) + 1} has zero length")


def joint_points(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> tuple[Array, Array]:
    """The joint centres in {F} [m] of pose(s) y, each of shape (..., 4, 3) (sec. 2).

    Returns (base, platform): base rows are A0, B0, C0, D0 (fixed); platform rows are A1, B1, C1, Om, so
    limb i runs from base[i] to platform[i] and |platform[i] - base[i]| is q_i.
    """
    y = _as_poses(y)
    r, _, _, _ = _limb_geometry(y, geom)
    om = np.stack((y[..., 0], np.zeros_like(y[..., 0]), y[..., 1]), axis=-1)
    platform = np.concatenate((om[..., None, :] + r, om[..., None, :]), axis=-2)
    return np.broadcast_to(geom.base_points, platform.shape).copy(), platform


def inverse_kinematics(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> Array:
    """Actuated lengths q = (q13, q23, q33, q42) [m] of pose(s) y (sec. 3.2)."""
    _, d, _, _ = _limb_geometry(_as_poses(y), geom)
    return np.sqrt(np.einsum("...ij,...ij->...i", d, d))


def _unit_limbs(y: Array, geom: Geometry) -> tuple[Array, Array, Array, Array]:
    r, d, n, _ = _limb_geometry(y, geom)
    q = np.sqrt(np.einsum("...ij,...ij->...i", d, d))
    return r, d / q[..., None], n, q


def jacobian(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> Array:
    """J_D = dq/dy [(m or rad) -> m], shape (..., 4, 4) (paper eq. 15 with J_I = I, sec. 5)."""
    y = _as_poses(y)
    r, z, n, _ = _unit_limbs(y, geom)
    m = np.cross(r, z[..., :3, :])
    jd = np.zeros(y.shape[:-1] + (4, 4))
    jd[..., :, 0] = z[..., :, 0]
    jd[..., :, 1] = z[..., :, 2]
    jd[..., :3, 2] = m[..., 1]
    jd[..., :3, 3] = np.einsum("...ij,...j->...i", m, n)
    return jd


def tws(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> Array:
    """Transmission wrench screws (f; m about Om), unit force, shape (..., 4, 6) (paper eq. 34)."""
    y = _as_poses(y)
    r, z, _, _ = _unit_limbs(y, geom)
    out = np.zeros(y.shape[:-1] + (4, 6))
    out[..., :, :3] = z
    out[..., :3, 3:] = np.cross(r, z[..., :3, :])
    return out


def constraint_wrenches(y: ArrayLike) -> Array:
    """The RPU limb's two constraint wrenches (f; m), shape (..., 2, 6) (sec. 6)."""
    y = _as_poses(y)
    th = y[..., 2]
    out = np.zeros(y.shape[:-1] + (2, 6))
    out[..., 0, 1] = 1.0
    out[..., 1, 3] = np.cos(th)
    out[..., 1, 5] = -np.sin(th)
    return out


_MINOR_ROWS = np.array([[r for r in range(4) if r != i] for i in range(4)])


def _adjugate(jd: Array) -> Array:
    """adj(J) = det(J) J^-1, defined (rank 1) even at det J = 0; shape (..., 4, 4)."""
    sub = jd[..., _MINOR_ROWS[:, None, :, None], _MINOR_ROWS[None, :, None, :]]  # (..., 4, 4, 3, 3)
    a, b, c = sub[..., 0, 0], sub[..., 0, 1], sub[..., 0, 2]
    d, e, f = sub[..., 1, 0], sub[..., 1, 1], sub[..., 1, 2]
    g, h, k = sub[..., 2, 0], sub[..., 2, 1], sub[..., 2, 2]
    minors = a * (e * k - f * h) - b * (d * k - f * g) + c * (d * h - e * g)
    sign = np.array([[1.0, -1.0, 1.0, -1.0], [-1.0, 1.0, -1.0, 1.0]] * 2)
    return np.swapaxes(minors * sign, -1, -2)


def det_jd(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> Array:
    """det J_D [m^2/rad^2], unnormalised, the paper's |J_D| index before the absolute value (sec. 9)."""
    return np.linalg.det(jacobian(y, geom))


def _omega_from_adjugate(adj: Array) -> Array:
    # OTS_i = M(theta) J_D^-1 e_i has omega_i = a_i e_y + b_i n with e_y perpendicular to n, so the
    # angle between omega_i and omega_j is the planar angle of (a, b) (eq. 18); det cancels in it.
    a, b = adj[..., 2, :], adj[..., 3, :]
    ai, bi, aj, bj = a[..., _PAIR_I], b[..., _PAIR_I], a[..., _PAIR_J], b[..., _PAIR_J]
    dot = np.abs(ai * aj + bi * bj)
    cross = np.abs(ai * bj - bi * aj)
    with np.errstate(invalid="ignore"):
        deg = np.degrees(np.arctan2(cross, dot))
    zero = (np.hypot(ai, bi) == 0.0) | (np.hypot(aj, bj) == 0.0)
    return np.where(zero, np.nan, deg)


def omega_angles(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> Array:
    """The six OTS angles Omega_ij [deg], folded into [0, 90], order 12 13 14 23 24 34 (eq. 18, sec. 8).

    NaN where an OTS is a pure translation (|omega| = 0): treat as singular.
    """
    return _omega_from_adjugate(_adjugate(jacobian(y, geom)))


def omega_min(omega_deg: ArrayLike) -> tuple[Array, Array]:
    """Omega_min [deg] and its 0-based limb pair, shape (..., 2); NaN anywhere counts as 0 (singular)."""
    om = np.asarray(omega_deg, dtype=float)
    safe = np.where(np.isnan(om), 0.0, om)
    k = np.argmin(safe, axis=-1)
    pairs = np.array(OMEGA_PAIRS)[k]
    return np.take_along_axis(safe, k[..., None], axis=-1)[..., 0], pairs


def _twist_from_ydot(ydot: Array, th: Array) -> Array:
    ct, st = np.cos(th)[..., None], np.sin(th)[..., None]
    tdot, pdot = ydot[..., 2, :], ydot[..., 3, :]
    out = np.empty(ydot.shape[:-2] + (4, 6))
    out[..., 0] = pdot * st
    out[..., 1] = tdot
    out[..., 2] = pdot * ct
    out[..., 3] = ydot[..., 0, :]
    out[..., 4] = 0.0
    out[..., 5] = ydot[..., 1, :]
    return out


def _normalise_omega(twists: Array) -> Array:
    norm = np.linalg.norm(twists[..., :3], axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 0.0, twists / norm, np.nan)


def ots(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> Array:
    """Output twist screws (omega; v_Om) with |omega| = 1, via J_D^-1 (eqs. 16-17, sec. 7 method 2).

    Shape (..., 4, 6); row i is the platform twist when actuator i moves and the others are locked.
    The sign is arbitrary (the Omega folding removes it).
    """
    y = _as_poses(y)
    adj = _adjugate(jacobian(y, geom))
    return _normalise_omega(_twist_from_ydot(adj, y[..., 2]))


def ots_nullspace(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> Array:
    """OTS by the linear null space of the five reciprocity conditions (sec. 7 method 1), |omega| = 1."""
    y = _as_poses(y)
    wrenches = np.concatenate(
        (
            np.broadcast_to(tws(y, geom)[..., None, :, :], y.shape[:-1] + (4, 4, 6)),
            np.broadcast_to(constraint_wrenches(y)[..., None, :, :], y.shape[:-1] + (4, 2, 6)),
        ),
        axis=-2,
    )
    keep = np.array([[j for j in range(6) if j != i] for i in range(4)])
    rows = wrenches[..., np.arange(4)[:, None], keep, :]  # (..., 4, 5, 6): all but limb i's own TWS
    # wrench o twist = f . v + m . omega: a dot product of the twist (omega; v) with (m; f).
    a = np.concatenate((rows[..., 3:], rows[..., :3]), axis=-1)
    _, _, vh = np.linalg.svd(a)
    return _normalise_omega(vh[..., -1, :])


def passive_angles(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> Array:
    """Passive joint angles (q11, q12, q21, q22, q31, q32, q41) [rad], lab convention (sec. 3.2)."""
    y = _as_poses(y)
    _, d, _, _ = _limb_geometry(y, geom)
    dx, dy, dz = d[..., :3, 0], d[..., :3, 1], d[..., :3, 2]
    qi1 = np.arctan2(dz, dx)
    qi2 = np.arctan2(np.hypot(dx, dz), -dy)
    out = np.empty(y.shape[:-1] + (7,))
    out[..., 0:6:2] = qi1
    out[..., 1:6:2] = qi2
    out[..., 6] = np.arctan2(geom.d_s - y[..., 0], y[..., 1])
    return out


def limb_normal_angles(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> Array:
    """Angle between each limb and the platform normal n [rad], shape (..., 4) (sec. 3.2 joint limits)."""
    y = _as_poses(y)
    _, z, n, _ = _unit_limbs(y, geom)
    c = np.einsum("...ij,...j->...i", z, n)
    return np.arccos(np.clip(c, -1.0, 1.0))


def within_limits(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> NDArray[np.bool_]:
    """Whether each pose is inside the actuator ranges and the 38 deg / 90 deg joint limits, shape (...)."""
    y = _as_poses(y)
    q = inverse_kinematics(y, geom)
    ang = limb_normal_angles(y, geom)
    lim = np.array([geom.spherical_limit_rad] * 3 + [geom.universal_limit_rad])
    ok = (q >= geom.q_min_array) & (q <= geom.q_max_array) & (ang <= lim)
    return np.all(ok, axis=-1)


def limit_violations(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> list[str]:
    """Human-readable actuator-range and joint-angle violations at one pose (empty when within limits)."""
    y = _as_poses(y)
    if y.shape != (4,):
        raise ValueError("limit_violations takes one pose of shape (4,)")
    q = inverse_kinematics(y, geom)
    ang = np.degrees(limb_normal_angles(y, geom))
    out: list[str] = []
    names = ("q13", "q23", "q33", "q42")
    for i in range(4):
        if q[i] < geom.q_min[i]:
            out.append(f"{names[i]} = {q[i]:.4f} m is below its minimum {geom.q_min[i]:.4f} m")
        elif q[i] > geom.q_max[i]:
            out.append(f"{names[i]} = {q[i]:.4f} m is above its maximum {geom.q_max[i]:.4f} m")
    sph = math.degrees(geom.spherical_limit_rad)
    for i in range(3):
        if ang[i] > sph:
            out.append(f"spherical joint of limb {i + 1} at {ang[i]:.2f} deg exceeds {sph:.0f} deg")
    uni = math.degrees(geom.universal_limit_rad)
    if ang[3] > uni:
        out.append(f"universal joint of limb 4 at {ang[3]:.2f} deg exceeds {uni:.0f} deg")
    return out


# ---------------------------------------------------------------------------------------------------------
# One pose through the compiled kernels (controlcore/_kernels.c), which the tick and the plant call directly:
# a 4x4 numpy call costs microseconds of overhead each.  tests/test_kernels.py holds them to the array
# functions above.


def evaluate_pose(y: Sequence[float] | Array, geom: Geometry = PAPER_GEOMETRY) -> PoseIndices:
    """IK, J_D, det J_D and the six Omega_ij at one pose, compiled.

    A pure-translation OTS (a zero (a, b) column of adj(J_D)) gives NaN in every pair it is in, and counts
    as 0 for the minimum; the pair is the first smallest in the order 12 13 14 23 24 34.
    """
    y0, y1, y2, y3 = map(float, y)
    return pose_indices(*_kernels.pose_indices(y0, y1, y2, y3, geom._scalars))


def pose_indices(
    q: list[float], jd: list[list[float]], det: float, omega: list[float], best: float, best_k: int
) -> PoseIndices:
    """PoseIndices from the tuple of _kernels.pose_indices."""
    # J_D from a flat list: a nested one costs numpy twice as much to convert
    flat = np.array([*jd[0], *jd[1], *jd[2], *jd[3]]).reshape(4, 4)
    return PoseIndices(np.array(q), flat, det, np.array(omega), best, OMEGA_PAIRS[best_k])


def forward_kinematics(
    q: ArrayLike,
    guess: ArrayLike = LAB_START_POSE,
    geom: Geometry = PAPER_GEOMETRY,
    *,
    tol_m: float = 1e-13,
    max_iter: int = 30,
) -> FKResult:
    """Pose y from lengths q by Newton on IK(y) - q = 0 with the analytic J_D (sec. 4.2).

    ``guess`` is the warm start (the previous sample's pose on the tick).  Raises FKError when the
    residual does not fall below ``tol_m`` within ``max_iter`` iterations, when the solution is not a
    pose of the robot (platform below the base, tilt or spin of 90 deg or more: the mirror images of
    the closed-form distances), or when its det J_D has another sign than the guess's (another
    assembly mode).  ``tol_m`` = 1e-13 m keeps |y error| near 1e-12 at cond(J_D) ~ 30; angles are
    returned wrapped into (-pi, pi].
    """
    qv = np.asarray(q, dtype=float).ravel().tolist()
    yv = np.asarray(guess, dtype=float).ravel().tolist()
    if len(qv) != 4 or len(yv) != 4:
        raise ValueError("forward kinematics takes 4 lengths and a 4-coordinate guess")
    if not all(map(math.isfinite, qv + yv)):
        raise FKError("lengths and guess must be finite numbers")
    g = geom._scalars
    qk, jd = _kernels.ik_jd(*yv, g)
    yv, _, _, det, it = _fk_newton(qv, yv, qk, jd, _kernels.det(jd), g, tol_m, max_iter)
    return FKResult(y=np.array(yv), iterations=it, det_jd=det)


def _fk_newton(
    qv: list, yv: list, qk: list, jd: list, det0: float, g: tuple[float, ...], tol_m: float, max_iter: int
) -> tuple[list, list | None, list | None, float, int]:
    """forward_kinematics' Newton loop from the guess yv, with IK(yv) = (qk, jd) and the guess's det0.

    Returns the solution, IK and J_D at it (None if wrapping the angles changed it: then they were
    evaluated at the unwrapped angles), its det J_D and the iteration count.
    """
    status, yv, qk, jd, det, it = _kernels.fk_newton(qv, yv, qk, jd, det0, g, tol_m, max_iter)
    if status == 0:
        return yv, qk, jd, det, it
    if status == 1:
        raise FKError(
            "forward kinematics converged to a mirror solution that is not a pose of the robot "
            f"(zm {yv[1]:.3f} m, theta {yv[2]:.3f} rad, psi {yv[3]:.3f} rad)"
        )
    if status == 2:
        raise FKError(
            f"forward kinematics converged into another assembly mode (det J_D {det:+.4g}, guess {det0:+.4g})"
        )
    if status == 3:
        raise FKError("forward kinematics met a singular J_D (Type II singularity)")
    raise FKError(f"forward kinematics did not converge to {tol_m:g} m in {max_iter} iterations")


class FKTracker:
    """Warm-started FK of a stream of encoder readings (an operator's FK monitor), in plain floats.

    ``update(q)`` is ``forward_kinematics(q, previous solution, geom, tol_m=..., max_iter=...).y``
    (the same pose, checks and FKError), without its conversions and without re-evaluating IK at the
    guess: the previous solution's IK and det J_D are kept from its last iteration.  After an FKError
    the tracker keeps its last good pose.
    """

    def __init__(
        self, guess: ArrayLike, geom: Geometry = PAPER_GEOMETRY, *, tol_m: float = 1e-13, max_iter: int = 30
    ) -> None:
        yv = np.asarray(guess, dtype=float).ravel().tolist()
        if len(yv) != 4:
            raise ValueError("forward kinematics takes a 4-coordinate guess")
        if not all(map(math.isfinite, yv)):
            raise FKError("lengths and guess must be finite numbers")
        self._g = geom._scalars
        self.tol_m, self.max_iter = tol_m, max_iter
        self.y = yv
        self._qk, self._jd = _kernels.ik_jd(*yv, self._g)
        self._det = _kernels.det(self._jd)

    def update(self, q: list[float]) -> list[float]:
        """The pose [m, m, rad, rad] of lengths q (4 floats), from the previous one; raises FKError."""
        q0, q1, q2, q3 = q
        isfinite = math.isfinite
        if not (isfinite(q0) and isfinite(q1) and isfinite(q2) and isfinite(q3)):
            raise FKError("lengths and guess must be finite numbers")
        yv, qk, jd, det, _ = _fk_newton(
            [q0, q1, q2, q3], list(self.y), self._qk, self._jd, self._det, self._g, self.tol_m, self.max_iter
        )
        if qk is None or jd is None:  # the angles were wrapped by whole turns: IK at the returned pose
            qk, jd = _kernels.ik_jd(*yv, self._g)
            det = _kernels.det(jd)
        self.y, self._qk, self._jd, self._det = yv, qk, jd, det
        return yv


def forward_kinematics_table(
    q: ArrayLike,
    guess: ArrayLike = LAB_START_POSE,
    geom: Geometry = PAPER_GEOMETRY,
    *,
    tol_m: float = 1e-13,
    max_iter: int = 30,
) -> Array:
    """FK of a whole (N, 4) table of lengths, row by row, each row warm-started from the previous one."""
    qt = np.asarray(q, dtype=float)
    if qt.ndim != 2 or qt.shape[1] != 4:
        raise ValueError(f"a length table has shape (N, 4), got {qt.shape}")
    out = np.empty_like(qt)
    prev = np.asarray(guess, dtype=float)
    for k in range(qt.shape[0]):
        try:
            prev = forward_kinematics(qt[k], prev, geom, tol_m=tol_m, max_iter=max_iter).y
        except FKError as exc:
            raise FKError(f"row {k + 1}: {exc}") from None
        out[k] = prev
    return out
