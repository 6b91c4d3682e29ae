"""Motion limits of an exercise table: checked when a profile is uploaded and again when the core loads it.

Four checks, each refusing with a ``MotionLimitError`` (a ValueError) that names the 1-based row, the DOF and
the figure with its unit:

* the period: one row per control period of the core (``CORE_PERIOD_S``, 10 ms).  An upload at another
  period between ``MIN_PERIOD_S`` and ``MAX_PERIOD_S`` is resampled to it (``resample_to_period``, the caller
  says so); any other period (0, 1e-300, nan, a second) is refused.
* the length: at least ``MIN_DURATION_S`` (1 s) from the first row to the last.
* speed per DOF, judged over a ``window_s`` (50 ms) window, not between two rows: motion-capture noise in a
  recorded trajectory steps a DOF by a fraction of a millimetre each row (0.5 mm in 10 ms is 50 mm/s), which
  over five rows is a fifth of that, while a 20 cm jump in one row is still 4 m/s.  Defaults 50 mm/s for xm and zm,
  20 deg/s for theta and psi (``MotionLimits``).  The lab's T1 peaks at 20 mm/s and 2 deg/s.
* acceleration, judged on what the robot is asked to do: the reproduction of the table by the joint DMP the
  controller builds (``controlcore.controller``: the table's IK lengths fitted by ``DMP(design_msd(G_eva,
  t_s_eva), dt)``, rolled out from rest), not the table's raw second differences.  The lab's tables step their
  speed within one row (2 m/s² and 200 deg/s² raw in T1), which the DMP, a critically damped 0.2 s system,
  turns into at most 0.070 m/s² on an actuator (T1; T2 holds still).  The default bound is 2 m/s² per actuator:
  a 28-fold margin over T1; tables that keep the speed limits while stepping their speed pass (a reversal from
  +50 to -50 mm/s in zm, or +20 to -20 deg/s in theta, in one row: 0.27 m/s²); and so does the jolt the joint
  DMP, as fitted today, gives a table whose last row is not its first at the table's second row (its forcing
  term misses k (y0 - g) there by a few per cent: 1.3 m/s² for T1's first 10 s, which end 70 mm of actuator
  travel away).  Refused: a table that starts already moving at 50 mm/s (the DMP starts at rest: 2.8 m/s² at
  its second row), or a 20 cm jump (3.4 m/s², besides its 4 m/s).

Pure: numpy and controlcore's math, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controlcore.dmp import DMP, design_msd
from controlcore.kinematics import inverse_kinematics

__all__ = [
    "CORE_PERIOD_S",
    "MIN_DURATION_S",
    "AccelerationLimitError",
    "DurationError",
    "MotionLimitError",
    "MotionLimits",
    "MotionReport",
    "PeriodError",
    "SpeedLimitError",
    "check_duration",
    "check_motion",
    "check_period",
    "reproduction_accelerations",
    "resample_to_period",
    "window_speeds",
]

Array = NDArray[np.float64]

CORE_PERIOD_S = 0.01
"""The core's control period: one table row per tick."""
MIN_PERIOD_S = 0.001
MAX_PERIOD_S = 0.1
"""Periods an upload may be recorded at (resampled to CORE_PERIOD_S): 1 kHz to 10 Hz."""
MIN_DURATION_S = 1.0
DOFS = ("xm", "zm", "theta", "psi")
_ANGULAR = (False, False, True, True)
# The joint DMP's design, as ControllerConfig's defaults (sec. VII.B): G_eva 0.001 m/N, t_s_eva 0.2 s, the exact
# 2 % settling rule.  Not imported from the controller, so that these checks stay on the public DMP API.
DMP_GAIN_M_PER_N = 0.001
DMP_SETTLING_S = 0.2


class MotionLimitError(ValueError):
    """A table the robot must not be asked to follow; the message names the row, the DOF and the figure."""


class PeriodError(MotionLimitError):
    pass


class DurationError(MotionLimitError):
    pass


class SpeedLimitError(MotionLimitError):
    def __init__(self, message: str, row: int, dof: str, speed: float, limit: float) -> None:
        super().__init__(message)
        self.row, self.dof, self.speed, self.limit = row, dof, speed, limit


class AccelerationLimitError(MotionLimitError):
    def __init__(self, message: str, row: int, actuator: int, accel_m_per_s2: float, limit: float) -> None:
        super().__init__(message)
        self.row, self.actuator, self.accel_m_per_s2, self.limit = row, actuator, accel_m_per_s2, limit


@dataclass(frozen=True)
class MotionLimits:
    """Per-DOF speed limits [m/s, rad/s], the window they are judged over [s] and the actuator acceleration
    bound of the DMP's reproduction [m/s²]."""

    speed_xm_m_per_s: float = 0.05
    speed_zm_m_per_s: float = 0.05
    speed_theta_rad_per_s: float = math.radians(20.0)
    speed_psi_rad_per_s: float = math.radians(20.0)
    window_s: float = 0.05
    accel_actuator_m_per_s2: float = 2.0

    def __post_init__(self) -> None:
        for name in (
            "speed_xm_m_per_s",
            "speed_zm_m_per_s",
            "speed_theta_rad_per_s",
            "speed_psi_rad_per_s",
            "window_s",
            "accel_actuator_m_per_s2",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"motion limit {name} must be positive and finite")

    @property
    def speeds(self) -> Array:
        return np.array(
            [self.speed_xm_m_per_s, self.speed_zm_m_per_s, self.speed_theta_rad_per_s, self.speed_psi_rad_per_s]
        )


DEFAULT_LIMITS = MotionLimits()


@dataclass(frozen=True)
class MotionReport:
    """What a table that passed asks of the robot: the peak 50 ms speed per DOF [m/s, m/s, rad/s, rad/s] and
    the peak actuator acceleration of the DMP's reproduction [m/s²]."""

    peak_speed: tuple[float, float, float, float]
    peak_accel_m_per_s2: float


def _speed_text(v: float, angular: bool) -> str:
    return f"{math.degrees(v):.1f} deg/s" if angular else f"{1e3 * v:.1f} mm/s"


def check_period(dt_s: float, period_s: float = CORE_PERIOD_S) -> bool:
    """Whether a table sampled at ``dt_s`` needs resampling to ``period_s``; PeriodError for a period that
    cannot be a recording's (not finite, or outside MIN_PERIOD_S-MAX_PERIOD_S)."""
    if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and MIN_PERIOD_S <= dt_s <= MAX_PERIOD_S):
        raise PeriodError(
            f"dt_s {dt_s!r} s is not a usable period: the core runs one row every {1e3 * period_s:g} ms, and a "
            f"table recorded at {1e3 * MIN_PERIOD_S:g}-{1e3 * MAX_PERIOD_S:g} ms per row is resampled to it"
        )
    return abs(dt_s - period_s) > 1e-9


def resample_to_period(table: Array, dt_s: float, period_s: float = CORE_PERIOD_S) -> Array:
    """``table`` (one row per ``dt_s``) at one row per ``period_s``, linearly interpolated per column over the
    same duration rounded to a whole number of periods; the first and last rows are kept exactly."""
    n = len(table)
    out_rows = round((n - 1) * dt_s / period_s) + 1
    at = np.linspace(0.0, n - 1.0, max(out_rows, 1))
    return np.column_stack([np.interp(at, np.arange(n), table[:, c]) for c in range(table.shape[1])])


def check_duration(rows: int, dt_s: float, min_s: float = MIN_DURATION_S) -> None:
    duration = (rows - 1) * dt_s
    if duration < min_s - 1e-9:
        raise DurationError(
            f"the table lasts {duration:.3g} s ({rows} rows at {1e3 * dt_s:g} ms): an exercise lasts at least "
            f"{min_s:g} s ({round(min_s / dt_s) + 1} rows)"
        )


def window_speeds(y: Array, dt_s: float, window_s: float = DEFAULT_LIMITS.window_s) -> Array:
    """|y[r] - y[r - w]| / (w dt) for rows r >= w (w = window_s / dt rows): (N - w, 4) [m/s, rad/s]; the whole
    table's span for a table shorter than the window."""
    w = max(1, round(window_s / dt_s))
    if len(y) <= w:
        w = len(y) - 1
    if w < 1:
        return np.zeros((0, y.shape[1]))
    return np.abs(y[w:] - y[:-w]) / (w * dt_s)


def reproduction_accelerations(y: Array, dt_s: float) -> Array:
    """Actuator accelerations [m/s²] of the joint DMP's reproduction of the pose table ``y``, (N, 4): the second
    central difference of the rollout at rows 1..N-2, 0 at the first and last rows."""
    q = inverse_kinematics(y)
    dmp = DMP(design_msd(DMP_GAIN_M_PER_N, DMP_SETTLING_S), dt_s).fit(q)
    r = dmp.rollout()
    acc = np.zeros_like(r)
    if len(r) >= 3:
        acc[1:-1] = (r[2:] - 2.0 * r[1:-1] + r[:-2]) / (dt_s * dt_s)
    return acc


def check_motion(y: Array, dt_s: float, limits: MotionLimits = DEFAULT_LIMITS) -> MotionReport:
    """Refuse (SpeedLimitError, AccelerationLimitError) a pose table (N, 4) [m, m, rad, rad] at ``dt_s`` that
    is too fast over any 50 ms window or whose DMP reproduction accelerates an actuator beyond the bound."""
    y = np.asarray(y, dtype=float)
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise PeriodError(f"dt_s {dt_s!r} s is not a period")
    speeds = window_speeds(y, dt_s, limits.window_s)
    w = len(y) - len(speeds)
    over = speeds > limits.speeds
    if over.any():
        k = int(np.flatnonzero(over.any(axis=1))[0])
        c = int(np.flatnonzero(over[k])[0])
        row = k + w + 1
        v, lim, ang = float(speeds[k, c]), float(limits.speeds[c]), _ANGULAR[c]
        raise SpeedLimitError(
            f"row {row}: {DOFS[c]} moves at {_speed_text(v, ang)} over {1e3 * w * dt_s:.0f} ms (rows {row - w}-{row}),"
            f" above its limit of {_speed_text(lim, ang)}",
            row,
            DOFS[c],
            v,
            lim,
        )
    acc = np.abs(reproduction_accelerations(y, dt_s))
    peak = float(acc.max()) if acc.size else 0.0
    if peak > limits.accel_actuator_m_per_s2:
        k, c = (int(i) for i in np.argwhere(acc > limits.accel_actuator_m_per_s2)[0])
        a = float(acc[k, c])
        raise AccelerationLimitError(
            f"row {k + 1}: actuator {c + 1} would accelerate at {a:.2f} m/s² as the DMP reproduces the table, "
            f"above the bound of {limits.accel_actuator_m_per_s2:g} m/s²",
            k + 1,
            c + 1,
            a,
            limits.accel_actuator_m_per_s2,
        )
    peaks = speeds.max(axis=0) if len(speeds) else np.zeros(4)
    p0, p1, p2, p3 = (float(v) for v in peaks)
    return MotionReport((p0, p1, p2, p3), peak)
