"""Drawing geometry of the live 3D view, as pure functions of a pose and the singularity indices.

Everything is in the fixed frame {F} of ``shared/spec/kinematics.md`` (lengths in m), which is viser's
world frame with +z up.  Quaternions are (w, x, y, z), viser's order, and map local coordinates to
their parent frame.  Nothing here touches viser or the network, so the numbers are testable alone.

Limb colours grade each limb's share in the approach of a Type II singularity (sec. 8-9):

* a limb outside the current Omega_min pair is green: it is not one of the two the evader moves;
* a limb of the pair gets the severity ``s = max(ramp(Omega_min, 2 deg), ramp(|det J_D|, 0.015))`` with
  ``ramp(v, lim) = clip((k lim - v) / ((k - 1) lim), 0, 1)`` and ``k = WARN_FACTOR = 2``: 0 (green) at
  twice a threshold or more, 0.5 (amber) half-way, 1 (red) at the paper's threshold or below it, the
  point where the evader engages;
* without indices (a state message whose Omega_min and det J_D are null) every limb is grey.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeGuard

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore.kinematics import PAPER_GEOMETRY, Geometry, joint_points

__all__ = [
    "AMBER",
    "DET_LIM",
    "GREEN",
    "GREY",
    "OMEGA_LIM_DEG",
    "RED",
    "WARN_FACTOR",
    "RobotDrawing",
    "cylinder_mesh",
    "icosphere_mesh",
    "limb_colors",
    "limb_severity",
    "pose_quaternion",
    "robot_drawing",
    "segment_transforms",
    "severity_color",
]

Array = NDArray[np.float64]

OMEGA_LIM_DEG = 2.0  # Omega_lim [deg] of the seed paper and the lab's sing.yaml
DET_LIM = 0.015  # |det J_D| limit [m^2/rad^2] of the same sources, configuration 1 (sec. 9)
WARN_FACTOR = 2.0  # a limb starts to leave green at this multiple of a threshold

GREEN = (46, 160, 67)
AMBER = (245, 166, 35)
RED = (214, 39, 40)
GREY = (150, 150, 150)


@dataclass(frozen=True)
class RobotDrawing:
    """What the view draws for one pose, all in {F} [m].

    ``base`` (4, 3): A0, B0, C0, D0; ``platform`` (4, 3): A1, B1, C1, Om; ``limbs`` (4, 2, 3): limb i from
    base[i] to platform[i]; ``position`` (3,): Om; ``wxyz`` (4,): the platform orientation R = Ry(theta) Rz(psi).
    """

    base: Array
    platform: Array
    limbs: Array
    position: Array
    wxyz: Array


def pose_quaternion(theta: ArrayLike, psi: ArrayLike) -> Array:
    """Unit quaternion (w, x, y, z) of R = Ry(theta) Rz(psi) (sec. 2.2), angles in rad, shape (..., 4).

    The product of the half-angle quaternions (cos t, 0, sin t, 0) (cos p, 0, 0, sin p).
    """
    t, p = np.asarray(theta, dtype=float) / 2.0, np.asarray(psi, dtype=float) / 2.0
    ct, st, cp, sp = np.cos(t), np.sin(t), np.cos(p), np.sin(p)
    return np.stack((ct * cp, st * sp, st * cp, ct * sp), axis=-1)


def robot_drawing(y: ArrayLike, geom: Geometry = PAPER_GEOMETRY) -> RobotDrawing:
    """The joint centres, limb segments and platform pose of one pose y = (xm, zm, theta, psi) [m, m, rad, rad]."""
    pose = np.asarray(y, dtype=float)
    if pose.shape != (4,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"a pose is 4 finite numbers (xm, zm, theta, psi), got {y!r}")
    base, platform = joint_points(pose, geom)
    return RobotDrawing(
        base=base,
        platform=platform,
        limbs=np.stack((base, platform), axis=-2),
        position=platform[3].copy(),
        wxyz=pose_quaternion(pose[2], pose[3]),
    )


def segment_transforms(segments: ArrayLike) -> tuple[Array, Array, Array]:
    """Pose of a cylinder along each segment, for a cylinder whose axis is its local +z (viser's).

    ``segments`` (..., 2, 3) [m] -> (centre (..., 3) [m], wxyz (..., 4), length (...) [m]).  The rotation
    is the shortest one taking +z onto the segment; a segment pointing straight down gets a half turn
    about x, and a zero-length one keeps the identity.
    """
    seg = np.asarray(segments, dtype=float)
    d = seg[..., 1, :] - seg[..., 0, :]
    length = np.linalg.norm(d, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(length[..., None] > 0.0, d / length[..., None], (0.0, 0.0, 1.0))
    # q = (1 + z.u, z x u) normalised is the half-way quaternion between +z and u
    q = np.stack((1.0 + u[..., 2], -u[..., 1], u[..., 0], np.zeros_like(length)), axis=-1)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    flipped = norm[..., 0] < 1e-9
    wxyz = np.where(flipped[..., None], (0.0, 1.0, 0.0, 0.0), q / np.where(flipped[..., None], 1.0, norm))
    return (seg[..., 0, :] + seg[..., 1, :]) / 2.0, wxyz, length


def cylinder_mesh(sides: int = 20) -> tuple[Array, NDArray[np.uint32]]:
    """A closed unit cylinder: radius 1, height 1 centred on the origin along +z; (vertices (V, 3), faces (F, 3)).

    Scaled per instance by (r, r, length) it draws a limb of radius r.  The caps have their own vertices
    so the shading keeps a sharp rim; faces wind counter-clockwise seen from outside.
    """
    a = 2.0 * np.pi * np.arange(sides) / sides
    ring = np.stack((np.cos(a), np.sin(a)), axis=-1)
    low, high = np.full((sides, 1), -0.5), np.full((sides, 1), 0.5)
    vertices = np.concatenate(
        (
            np.hstack((ring, low)),  # side, bottom ring: 0 .. n-1
            np.hstack((ring, high)),  # side, top ring: n .. 2n-1
            np.hstack((ring, low)),  # bottom cap ring: 2n .. 3n-1
            np.hstack((ring, high)),  # top cap ring: 3n .. 4n-1
            [[0.0, 0.0, -0.5], [0.0, 0.0, 0.5]],  # cap centres: 4n, 4n+1
        )
    )
    k = np.arange(sides)
    k1 = (k + 1) % sides
    n = sides
    faces = np.concatenate(
        (
            np.stack((k, k1, n + k1), axis=-1),
            np.stack((k, n + k1, n + k), axis=-1),
            np.stack((np.full(n, 4 * n), 2 * n + k1, 2 * n + k), axis=-1),
            np.stack((np.full(n, 4 * n + 1), 3 * n + k, 3 * n + k1), axis=-1),
        )
    )
    return vertices, faces.astype(np.uint32)


_ICOSAHEDRON_FACES = (
    (0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6),
    (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10),
    (8, 6, 7), (9, 8, 1),
)  # fmt: skip


def _split(vertices: list[Array], faces: list[tuple[int, int, int]]) -> list[tuple[int, int, int]]:
    """Each face in four, through its edges' midpoints on the unit sphere (appended to ``vertices`` once each)."""
    middle: dict[tuple[int, int], int] = {}

    def mid(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in middle:
            m = vertices[a] + vertices[b]
            vertices.append(m / np.linalg.norm(m))
            middle[key] = len(vertices) - 1
        return middle[key]

    out = []
    for a, b, c in faces:
        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        out += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
    return out


def icosphere_mesh(subdivisions: int = 2) -> tuple[Array, NDArray[np.uint32]]:
    """A unit sphere: an icosahedron whose faces are split in four ``subdivisions`` times, each new vertex
    pushed out to radius 1; (vertices (V, 3), faces (20 * 4**subdivisions, 3)), counter-clockwise seen from
    outside.  Scaled per instance by r it draws a joint of radius r; vertices are shared, so it shades smooth.
    """
    g = (1.0 + math.sqrt(5.0)) / 2.0
    corners: list[tuple[float, float, float]] = [
        (-1, g, 0),
        (1, g, 0),
        (-1, -g, 0),
        (1, -g, 0),
        (0, -1, g),
        (0, 1, g),
        (0, -1, -g),
        (0, 1, -g),
    ]
    corners += [(g, 0, -1), (g, 0, 1), (-g, 0, -1), (-g, 0, 1)]
    vertices = [np.array(c, dtype=float) / math.hypot(1.0, g) for c in corners]
    faces = list(_ICOSAHEDRON_FACES)
    for _ in range(subdivisions):
        faces = _split(vertices, faces)
    return np.array(vertices), np.array(faces, dtype=np.uint32)


def _ramp(value: float, lim: float) -> float:
    return min(1.0, max(0.0, (WARN_FACTOR * lim - value) / ((WARN_FACTOR - 1.0) * lim)))


def _finite(v: float | None) -> TypeGuard[float]:
    return v is not None and math.isfinite(v)


def limb_severity(omega_min_deg: float | None, det_jd: float | None, pair: ArrayLike) -> Array:
    """Severity in [0, 1] of each of the 4 limbs, NaN for all when neither index is known (module docstring).

    ``omega_min_deg`` [deg] and ``det_jd`` [m^2/rad^2] as in the state message (None or NaN: unknown);
    ``pair``: the two 1-based limb numbers of Omega_min, as in the state message.
    """
    known = [_ramp(abs(v), lim) for v, lim in ((omega_min_deg, OMEGA_LIM_DEG), (det_jd, DET_LIM)) if _finite(v)]
    if not known:
        return np.full(4, np.nan)
    out = np.zeros(4)
    for limb in np.asarray(pair, dtype=int).ravel():
        if not 1 <= limb <= 4:
            raise ValueError(f"pair holds limb numbers 1-4, got {pair!r}")
        out[limb - 1] = max(known)
    return out


def severity_color(s: float) -> tuple[int, int, int]:
    """RGB (0-255) of a severity: green at 0, amber at 0.5, red at 1, linear between; grey for NaN."""
    if not math.isfinite(s):
        return GREY
    s = min(1.0, max(0.0, s))
    lo, hi, f = (GREEN, AMBER, 2.0 * s) if s <= 0.5 else (AMBER, RED, 2.0 * s - 1.0)
    red, green, blue = (round(a + f * (b - a)) for a, b in zip(lo, hi, strict=True))
    return red, green, blue


def limb_colors(omega_min_deg: float | None, det_jd: float | None, pair: ArrayLike) -> list[tuple[int, int, int]]:
    """The RGB colour of each of the 4 limbs (``limb_severity`` then ``severity_color``)."""
    return [severity_color(float(s)) for s in limb_severity(omega_min_deg, det_jd, pair)]


SHANK_RADIUS_M = 0.045
SHANK_LENGTH_M = 0.38
ANKLE_HEIGHT_M = 0.07  # the ankle above the platform's plane [m]
FOOT_SIZE_M = (0.24, 0.09, 0.06)  # length (along the platform's x), width, height of the foot [m]


def leg_drawing() -> tuple[Array, Array, Array]:
    """The patient's foot strapped on the mobile platform and the shank above it, in the platform frame {M}
    (z along the platform's normal): (foot centre, shank centre, shank scale (r, r, length)) for a box
    and a unit cylinder (``cylinder_mesh``). An illustration of where the leg is, not a measured pose."""
    foot = np.array([0.03, 0.0, FOOT_SIZE_M[2] / 2])
    shank = np.array([0.0, 0.0, ANKLE_HEIGHT_M + SHANK_LENGTH_M / 2])
    return foot, shank, np.array([SHANK_RADIUS_M, SHANK_RADIUS_M, SHANK_LENGTH_M])
