"""The approach: a checked, speed-limited path from the measured pose to an exercise's first pose.

A session starts wherever the robot stands; the exercise's DMP starts at its profile's first row.  The
approach joins the two with a minimum-jerk quintic in the pose coordinates y = (xm, zm, theta, psi),

    y(t) = y0 + (y1 - y0) s(t / T),   s(u) = 10 u^3 - 15 u^4 + 6 u^5,

whose velocity and acceleration are zero at both ends and whose jerk is bounded (60 |y1 - y0| / T^3).
Its peak speed is s'(1/2) = 15/8 times the mean, |y1 - y0| 15 / (8 T), so T is the shortest whole number
of periods that keeps every coordinate within its limit (20 mm/s in xm, zm and 5 deg/s in theta, psi by
default), and at least ``min_duration_s``.

The path is checked before it is returned, on every sample: a distance bound (the approach is a short
move to the start, not an exercise: by default |(dxm, dzm)| <= 0.15 m and |dtheta|, |dpsi| <= 30 deg),
the actuator ranges and the 38 deg / 90 deg joint limits (kinematics.within_limits), and both singularity
indices above the evader's thresholds (Omega_min >= Omega_lim, |det J_D| >= |J_D|_lim, paper sec. V.B):
the evader is for the exercise, an approach must not need it.  A failed check raises ValueError whose
sentence names the check and the figure.  Pure: no I/O, numpy only (it runs once at a session's start).

``Approacher`` is the control loop's planner (controlcore.loop.ApproachPlanner): the path's lengths planned
at ``plan_fraction`` of the speed limits (the drives' tracking and the motion capture's noise ride on top of
the plan, and the measured speed must stay within the limits), then ``settle_s`` holding the first pose so
the exercise starts from rest; nothing at all when the robot already stands at the first pose.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore.evader import EvaderParams
from controlcore.kinematics import (
    PAPER_GEOMETRY,
    Geometry,
    check_pose,
    det_jd,
    inverse_kinematics,
    jacobian,
    limit_violations,
    omega_angles,
    omega_min,
    within_limits,
)

__all__ = ["Approach", "ApproachLimits", "Approacher", "plan_approach"]

Array = NDArray[np.float64]

# s'(1/2) of the minimum-jerk profile: its peak speed over its mean speed
PEAK_OVER_MEAN = 15.0 / 8.0


@dataclass(frozen=True)
class ApproachLimits:
    """Speed limits [m/s, rad/s], the distance bound [m, rad] and the shortest approach [s]."""

    speed_m_s: float = 0.020  # xm, zm
    speed_rad_s: float = math.radians(5.0)  # theta, psi
    max_distance_m: float = 0.15  # |(dxm, dzm)|
    max_angle_rad: float = math.radians(30.0)  # |dtheta|, |dpsi| each
    min_duration_s: float = 1.0
    # Approacher only: the robot already stands at the first pose within these [m, rad] (no approach) ...
    at_pose_m: float = 0.0005
    at_pose_rad: float = math.radians(0.2)
    settle_s: float = 0.3  # ... else it holds the first pose this long before the exercise [s]
    plan_fraction: float = 0.85  # and plans at this fraction of the speed limits

    def __post_init__(self) -> None:
        if not (0.1 <= self.plan_fraction <= 1.0):
            raise ValueError("approach limit plan_fraction must be between 0.1 and 1")
        for name in ("at_pose_m", "at_pose_rad", "settle_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"approach limit {name} must be finite and >= 0")
        for name in ("speed_m_s", "speed_rad_s", "max_distance_m", "max_angle_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"approach limit {name} must be positive and finite")
        if not (math.isfinite(self.min_duration_s) and self.min_duration_s >= 0.0):
            raise ValueError("approach limit min_duration_s must be a finite time >= 0 s")

    @property
    def speeds(self) -> Array:
        """Per coordinate (xm, zm, theta, psi) [m/s, m/s, rad/s, rad/s]."""
        return np.array([self.speed_m_s, self.speed_m_s, self.speed_rad_s, self.speed_rad_s])


@dataclass(frozen=True)
class Approach:
    """The sampled path: row k at t_s[k] = k dt, from the measured pose (row 0) to the first pose (last row)."""

    t_s: Array  # (N,) s
    poses: Array  # (N, 4) m, m, rad, rad
    rates: Array  # (N, 4) m/s, m/s, rad/s, rad/s
    lengths: Array  # (N, 4) m, q = IK(y)
    length_rates: Array  # (N, 4) m/s, qd = J_D(y) y_dot
    omega_min_deg: float  # the lowest Omega_min along the path
    det_jd_min: float  # the lowest |det J_D| along the path

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    @property
    def peak_speed(self) -> Array:
        """Largest |y_dot| per coordinate [m/s, m/s, rad/s, rad/s]."""
        return np.abs(self.rates).max(axis=0)


def _minimum_jerk(u: Array) -> tuple[Array, Array]:
    """s(u) and ds/du of the quintic with s(0) = 0, s(1) = 1 and zero first and second derivatives at both."""
    return u**3 * (10.0 + u * (-15.0 + 6.0 * u)), 30.0 * u**2 * (1.0 - u) ** 2


def plan_approach(
    y0: ArrayLike,
    y1: ArrayLike,
    dt_s: float = 0.01,
    limits: ApproachLimits | None = None,
    thresholds: EvaderParams | None = None,
    geom: Geometry = PAPER_GEOMETRY,
) -> Approach:
    """Plan and check the approach from the measured pose ``y0`` to the profile's first pose ``y1``.

    ``thresholds`` gives Omega_lim [deg] and |J_D|_lim (EvaderParams' omega_lim_deg and det_lim, the
    paper's 2 deg and 0.015 by default).  Raises ValueError naming the failed check and its figure.
    """
    lim = limits or ApproachLimits()
    thr = thresholds or EvaderParams()
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError("the approach's sample period dt_s must be a positive time in s")
    for name, y in (("measured pose", y0), ("first pose", y1)):
        try:
            check_pose(y, geom)
        except ValueError as exc:
            raise ValueError(f"the approach's {name} is not a pose of the robot: {exc}") from None
    a, b = np.asarray(y0, dtype=float), np.asarray(y1, dtype=float)
    delta = b - a

    distance = math.hypot(delta[0], delta[1])
    if distance > lim.max_distance_m:
        raise ValueError(
            f"the approach is {distance * 1e3:.0f} mm in (xm, zm), beyond the {lim.max_distance_m * 1e3:.0f} mm bound"
        )
    for k, name in ((2, "theta"), (3, "psi")):
        if abs(delta[k]) > lim.max_angle_rad:
            raise ValueError(
                f"the approach turns {name} by {math.degrees(abs(delta[k])):.1f} deg, "
                f"beyond the {math.degrees(lim.max_angle_rad):.1f} deg bound"
            )

    # the shortest whole number of periods within every speed limit (and the shortest duration)
    duration = max(float(np.max(PEAK_OVER_MEAN * np.abs(delta) / lim.speeds)), lim.min_duration_s)
    periods = max(1, math.ceil(duration / dt_s - 1e-9))
    t = np.arange(periods + 1, dtype=np.float64) * dt_s
    total = periods * dt_s
    s, ds = _minimum_jerk(np.asarray(t / total, dtype=np.float64))
    poses = a + s[:, None] * delta
    poses[-1] = b  # exactly the first pose, not its rounding
    rates = (ds / total)[:, None] * delta

    inside = within_limits(poses, geom)
    if not inside.all():
        k = int(np.flatnonzero(~inside)[0])
        raise ValueError(
            f"the approach leaves the robot's limits at t = {t[k]:.2f} s: {limit_violations(poses[k], geom)[0]}"
        )
    om = omega_min(omega_angles(poses, geom))[0]
    k = int(np.argmin(om))
    if om[k] < thr.omega_lim_deg:
        raise ValueError(
            f"the approach passes Omega_min {om[k]:.2f} deg at t = {t[k]:.2f} s, "
            f"below the {thr.omega_lim_deg:g} deg threshold (Type II singularity)"
        )
    det = np.abs(det_jd(poses, geom))
    j = int(np.argmin(det))
    if det[j] < thr.det_lim:
        raise ValueError(
            f"the approach passes |det J_D| {det[j]:.4f} at t = {t[j]:.2f} s, "
            f"below the {thr.det_lim:g} threshold (Type II singularity)"
        )
    lengths = inverse_kinematics(poses, geom)
    length_rates = np.einsum("nij,nj->ni", jacobian(poses, geom), rates)
    return Approach(t, poses, rates, lengths, length_rates, float(om[k]), float(det[j]))


class Approacher:
    """The loop's approach planner: ``(y_from, y_to, dt_s) -> (N, 4)`` actuator lengths, one per tick, from
    the first step after the measured pose to the end of the settle; (0, 4) when already at ``y_to``.
    Raises plan_approach's ValueError when the path fails a check."""

    def __init__(
        self,
        limits: ApproachLimits | None = None,
        thresholds: EvaderParams | None = None,
        geom: Geometry = PAPER_GEOMETRY,
    ) -> None:
        self.limits = lim = limits or ApproachLimits()
        self.thresholds = thresholds
        self.geom = geom
        k = lim.plan_fraction
        self._plan = dataclasses.replace(lim, speed_m_s=k * lim.speed_m_s, speed_rad_s=k * lim.speed_rad_s)

    def __call__(self, y_from: ArrayLike, y_to: ArrayLike, dt_s: float) -> Array:
        lim = self.limits
        d = np.abs(np.asarray(y_to, dtype=float) - np.asarray(y_from, dtype=float))
        if max(d[0], d[1]) <= lim.at_pose_m and max(d[2], d[3]) <= lim.at_pose_rad:
            return np.empty((0, 4))
        q = plan_approach(y_from, y_to, dt_s, self._plan, self.thresholds, self.geom).lengths
        return np.vstack([q[1:], np.repeat(q[-1:], round(lim.settle_s / dt_s), axis=0)])
