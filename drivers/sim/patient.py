"""The simulated patient: the generalized force W_ext [N, N, N·m, N·m] the leg applies to the platform.

W_ext(t, y, y') = scripted active push (piecewise-linear over time, held after the last breakpoint)
                  - K_leg (y - y_rest) - D_leg y'              (a passive leg about its rest pose)

The leg's weight is part of the rigid body (dynamics.BodyParams) and is tared out of the F/T reading,
as a therapist tares the sensor with the leg strapped in.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Patient", "PatientSpec"]

Array = NDArray[np.float64]
Vec4 = tuple[float, float, float, float]
DOF_NAMES = ("xm", "zm", "theta", "psi")


def _vec4(v: list[float]) -> Vec4:
    return (v[0], v[1], v[2], v[3])


@dataclass(frozen=True)
class PatientSpec:
    """``script``: (t [s], W (4,)) breakpoints, times increasing; before the first one W is 0."""

    script: tuple[tuple[float, Vec4], ...] = ()
    stiffness: Vec4 = (0.0, 0.0, 0.0, 0.0)  # N/m, N/m, N·m/rad, N·m/rad
    damping: Vec4 = (0.0, 0.0, 0.0, 0.0)  # N·s/m, N·s/m, N·m·s/rad, N·m·s/rad
    rest_pose: Vec4 | None = None  # None: the pose where the simulation starts

    def __post_init__(self) -> None:
        times = [t for t, _ in self.script]
        if any(b <= a for a, b in pairwise(times)):
            raise ValueError("patient script times must be strictly increasing")
        for t, w in self.script:
            if not math.isfinite(t) or len(w) != 4 or not all(math.isfinite(v) for v in w):
                raise ValueError("each patient script breakpoint is (t_s, four finite generalized forces)")
        for name in ("stiffness", "damping"):
            v = getattr(self, name)
            if len(v) != 4 or not all(math.isfinite(x) and x >= 0.0 for x in v):
                raise ValueError(f"patient {name} must be 4 finite non-negative values")

    @classmethod
    def psi_push(cls, peak_nm: float = 20.0, start_s: float = 5.0, ramp_s: float = 40.0) -> PatientSpec:
        """T2's patient: a torque about psi ramping from 0 to ``peak_nm`` and held (paper sec. VII.C.2)."""
        return cls(
            script=((start_s, (0.0, 0.0, 0.0, 0.0)), (start_s + ramp_s, (0.0, 0.0, 0.0, peak_nm))),
            stiffness=(50.0, 50.0, 2.0, 1.0),
            damping=(20.0, 20.0, 1.0, 0.5),
        )

    @classmethod
    def parse(cls, text: str) -> PatientSpec:
        """From the command line: comma-separated ``none``, ``leg`` (a passive leg) and
        ``push:DOF=PEAK@START-END`` (a push on xm, zm [N] or theta, psi [N·m] ramping from 0 at START s
        to PEAK at END s, then held); e.g. ``leg,push:psi=20@5-65``.
        """
        leg = cls.relaxed_leg()
        stiffness, damping = (0.0,) * 4, (0.0,) * 4
        breakpoints: dict[float, list[float]] = {}
        pushes: list[tuple[int, float, float, float]] = []
        for raw in (p.strip() for p in text.split(",")):
            if raw in ("", "none"):
                continue
            if raw == "leg":
                stiffness, damping = leg.stiffness, leg.damping
                continue
            if not raw.startswith("push:") or "=" not in raw or "@" not in raw or "-" not in raw.split("@")[-1]:
                raise ValueError(f"patient term {raw!r} is not none, leg or push:DOF=PEAK@START-END")
            dof, rest = raw[5:].split("=", 1)
            if dof not in DOF_NAMES:
                raise ValueError(f"patient push DOF {dof!r} is not one of {', '.join(DOF_NAMES)}")
            peak_s, window = rest.split("@", 1)
            start_s, end_s = window.split("-", 1)
            try:
                peak, start, end = float(peak_s), float(start_s), float(end_s)
            except ValueError:
                raise ValueError(f"patient term {raw!r} needs numbers for PEAK, START and END") from None
            if not (math.isfinite(peak) and math.isfinite(start) and math.isfinite(end) and 0.0 <= start < end):
                raise ValueError(f"patient term {raw!r} needs finite numbers with 0 <= START < END")
            pushes.append((DOF_NAMES.index(dof), peak, start, end))
        for _, _, start, end in pushes:
            breakpoints.setdefault(start, [0.0] * 4)
            breakpoints.setdefault(end, [0.0] * 4)
        times = sorted(breakpoints)
        for axis, peak, start, end in pushes:
            for t in times:
                frac = min(1.0, max(0.0, (t - start) / (end - start)))
                breakpoints[t][axis] += frac * peak
        script = tuple((t, _vec4(breakpoints[t])) for t in times)
        return cls(script=script, stiffness=stiffness, damping=damping)

    @classmethod
    def relaxed_leg(cls) -> PatientSpec:
        """A passive leg that follows the robot: light stiffness and damping, no active push."""
        return cls(stiffness=(50.0, 50.0, 2.0, 1.0), damping=(20.0, 20.0, 1.0, 0.5))


class Patient:
    def __init__(self, spec: PatientSpec, y_start: ArrayLike) -> None:
        self.spec = spec
        self._t = [t for t, _ in spec.script]
        self._w = [list(w) for _, w in spec.script]
        self._k = list(spec.stiffness)
        self._d = list(spec.damping)
        self._rest = [float(v) for v in (spec.rest_pose if spec.rest_pose is not None else np.asarray(y_start))]
        self._passive = any(v != 0.0 for v in self._k + self._d)
        self.none = not self._passive and all(v == 0.0 for w in self._w for v in w)  # W_ext = 0 at all times
        self._seg = 0  # the script segment of the last call (time only moves on)

    def active(self, t_s: float) -> list[float]:
        """The scripted push at time t_s (piecewise linear, held after the last breakpoint)."""
        ts = self._t
        if not ts or t_s < ts[0]:
            return [0.0, 0.0, 0.0, 0.0]
        if t_s >= ts[-1]:
            return list(self._w[-1])
        k = self._seg
        if not ts[k] <= t_s < ts[k + 1]:
            k = self._seg = bisect.bisect_right(ts, t_s) - 1
        a = (t_s - ts[k]) / (ts[k + 1] - ts[k])
        (p0, p1, p2, p3), (n0, n1, n2, n3) = self._w[k], self._w[k + 1]
        return [p0 + a * (n0 - p0), p1 + a * (n1 - p1), p2 + a * (n2 - p2), p3 + a * (n3 - p3)]

    def force(self, t_s: float, y: list[float], yd: list[float]) -> list[float]:
        """W_ext [N, N, N·m, N·m] at time t_s, pose y and rate yd."""
        w0, w1, w2, w3 = self.active(t_s)
        if not self._passive:  # no leg: the push alone (k = d = 0 would subtract only zeros)
            return [w0, w1, w2, w3]
        (k0, k1, k2, k3), (d0, d1, d2, d3), (r0, r1, r2, r3) = self._k, self._d, self._rest
        (y0, y1, y2, y3), (v0, v1, v2, v3) = y, yd
        return [
            w0 - k0 * (y0 - r0) - d0 * v0,
            w1 - k1 * (y1 - r1) - d1 * v1,
            w2 - k2 * (y2 - r2) - d2 * v2,
            w3 - k3 * (y3 - r3) - d3 * v3,
        ]
