"""Parsing and feasibility of uploaded exercise tables (pure: numpy and controlcore, no database).

``ok`` = within the actuator ranges and joint limits on every row AND no singular row; ``verdict`` says what
the robot will do with it (``verdict``); a singular row is one
where Omega_min < 2 deg or |det J_D| < 0.015 (the thresholds of ``SINGULAR_OMEGA_DEG``/``SINGULAR_DET``).
Poses the robot cannot be assembled in, angles that look like degrees, malformed tables and tables the robot
must not be asked to follow (``controlcore.motion_limits``: too fast over 50 ms, a DMP reproduction that
accelerates too hard, shorter than 1 s, a period no recording has) are refused (:class:`Invalid`); out-of-limit
and singular tables are stored with ``ok`` false and the reasons in ``problems``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.crud.errors import Invalid
from controlcore import motion_limits
from controlcore.kinematics import check_pose, det_jd, inverse_kinematics, limit_violations, omega_angles, omega_min
from controlcore.kinematics import within_limits as kin_within_limits
from controlcore.motion_limits import CORE_PERIOD_S
from controlcore.profiles import FORCE_COLUMNS, POSE_COLUMNS, TableError, parse_table

Array = NDArray[np.float64]

SINGULAR_OMEGA_DEG = 2.0
SINGULAR_DET = 0.015


def decode(field: str, raw: bytes) -> str:
    if not raw.strip():
        raise Invalid(field, f"{field} is empty")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise Invalid(field, f"{field} is not UTF-8 text") from None


def parse(field: str, raw: bytes, dt_s: float, force: bool = False) -> Array:
    """The (N, 4) table of the upload ``field`` (lab text format or CSV with a header)."""
    try:
        return parse_table(decode(field, raw), FORCE_COLUMNS if force else POSE_COLUMNS, field, dt_s)
    except TableError as exc:
        raise Invalid(field, str(exc)) from None


def check_assemblable(field: str, y: Array) -> None:
    """Refuse angles in degrees and poses without inverse kinematics, naming the first bad row (1-based).

    Vectorised screen, then ``check_pose`` on the first failing row for its message (same rule as
    ``controlcore.tracking.validate_profile``, without a Python loop over 8000 rows)."""
    for col, name in ((3, "psi"), (2, "theta")):
        big = np.flatnonzero(np.abs(y[:, col]) > math.pi)
        if big.size:
            r = int(big[0])
            raise Invalid(
                field,
                f"{field} column {name} looks like degrees (row {r + 1}: |{name}| = {abs(y[r, col]):.4g} > pi); "
                "angles must be in radians",
            )
    bad = (y[:, 1] <= 0.0) | (np.abs(y[:, 2]) >= math.pi / 2) | (np.abs(y[:, 3]) >= math.pi / 2)
    if not bad.any():
        bad = inverse_kinematics(y).min(axis=1) < 1e-6
    if bad.any():
        r = int(np.flatnonzero(bad)[0])
        try:
            check_pose(y[r])
        except ValueError as exc:
            raise Invalid(field, f"{field} row {r + 1}: {exc}") from None


def check_dt(field: str, dt_s: float) -> bool:
    """Whether a table at ``dt_s`` is resampled to the core's period; Invalid for a period no recording has."""
    try:
        return motion_limits.check_period(dt_s)
    except motion_limits.MotionLimitError as exc:
        raise Invalid(field, f"{field}: {exc}") from None


def check_motion(field: str, y: Array) -> dict[str, Any]:
    """Refuse (Invalid naming the row and the figure) a pose table at the core's period that is under 1 s, too
    fast over 50 ms or whose DMP reproduction accelerates an actuator too hard; else its figures."""
    try:
        motion_limits.check_duration(len(y), CORE_PERIOD_S)
        r = motion_limits.check_motion(y, CORE_PERIOD_S)
    except motion_limits.MotionLimitError as exc:
        raise Invalid(field, f"{field} {exc}" if str(exc).startswith("row ") else f"{field}: {exc}") from None
    return {
        "peak_speed_50ms": list(r.peak_speed),
        "peak_accel_m_per_s2": r.peak_accel_m_per_s2,
        "limits": {
            "speed": motion_limits.DEFAULT_LIMITS.speeds.tolist(),
            "window_s": motion_limits.DEFAULT_LIMITS.window_s,
            "accel_actuator_m_per_s2": motion_limits.DEFAULT_LIMITS.accel_actuator_m_per_s2,
        },
    }


def _ranges(mask: NDArray[np.bool_]) -> list[list[int]]:
    """1-based inclusive [first, last] row ranges where ``mask`` is true."""
    if not mask.any():
        return []
    m = np.concatenate(([False], mask, [False])).astype(np.int8)
    d = np.diff(m)
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [[int(s) + 1, int(e)] for s, e in zip(starts, ends, strict=True)]


def indices(y: Array) -> tuple[Array, Array]:
    """Omega_min [deg] and det J_D per row."""
    om, _ = omega_min(omega_angles(y))
    return om, det_jd(y)


def verdict(within_limits: bool, singular: bool) -> str:
    """What the robot will do with the profile: "clear" (within every limit, no singular stretch),
    "evasion" (within every limit, with singular stretches the evader will handle) or "outside_limits"."""
    if not within_limits:
        return "outside_limits"
    return "evasion" if singular else "clear"


def feasibility(y: Array, dt_s: float) -> dict[str, Any]:
    """The report stored with a profile (see the module docstring for ``ok``)."""
    ok_rows = kin_within_limits(y)
    om, det = indices(y)
    singular = (om < SINGULAR_OMEGA_DEG) | (np.abs(det) < SINGULAR_DET)
    ranges = _ranges(singular)
    speed = np.abs(np.diff(y, axis=0)).max(axis=0) / dt_s if len(y) > 1 else np.zeros(4)
    problems: list[str] = []
    if not ok_rows.all():
        out = np.flatnonzero(~ok_rows)
        first = int(out[0])
        problems.append(
            f"{out.size} row(s) outside the limits, first row {first + 1}: {'; '.join(limit_violations(y[first]))}"
        )
    if ranges:
        problems.append(
            f"{int(singular.sum())} row(s) near a singularity (Omega_min < {SINGULAR_OMEGA_DEG:g} deg or "
            f"|det J_D| < {SINGULAR_DET:g}) in {len(ranges)} stretch(es), first rows {ranges[0][0]}-{ranges[0][1]}"
        )
    return {
        "ok": bool(ok_rows.all()) and not ranges,
        "verdict": verdict(bool(ok_rows.all()), bool(ranges)),
        "within_limits": bool(ok_rows.all()),
        "omega_min_deg": float(om.min()),
        "det_jd_min": float(np.abs(det).min()),
        "singular_rows": ranges,
        "singular_s": [[(a - 1) * dt_s, (b - 1) * dt_s] for a, b in ranges],
        "max_speed": [float(v) for v in speed],
        "problems": problems,
    }


def complete(report: dict[str, Any], dt_s: float) -> dict[str, Any]:
    """A stored report with ``verdict`` and ``singular_s``, which reports stored before them lack (both follow
    from the rest)."""
    if "verdict" in report and "singular_s" in report:
        return report
    return {
        "verdict": verdict(report["within_limits"], bool(report["singular_rows"])),
        "singular_s": [[(a - 1) * dt_s, (b - 1) * dt_s] for a, b in report["singular_rows"]],
        **report,
    }


def to_bytes(a: Array) -> bytes:
    return np.ascontiguousarray(a, dtype="<f8").tobytes()


def from_bytes(b: bytes, rows: int) -> Array:
    return np.frombuffer(b, dtype="<f8").reshape(rows, 4)
