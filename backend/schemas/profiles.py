"""Exercise profiles: the upload's report and read views (profiles are immutable: no update schema)."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class MotionLimitsUsed(BaseModel):
    speed: list[float] = Field(description="per-DOF speed limits [m/s, m/s, rad/s, rad/s]")
    window_s: float = Field(description="the window the speeds are judged over [s]")
    accel_actuator_m_per_s2: float = Field(description="bound on the DMP reproduction's actuator acceleration")


class MotionFigures(BaseModel):
    peak_speed_50ms: list[float] = Field(
        description="largest speed over a 50 ms window per DOF [m/s, m/s, rad/s, rad/s]"
    )
    peak_accel_m_per_s2: float = Field(description="largest actuator acceleration of the joint DMP's reproduction")
    limits: MotionLimitsUsed


class Feasibility(BaseModel):
    ok: bool = Field(description="within_limits and no singular rows")
    verdict: Literal["clear", "evasion", "outside_limits"] = Field(
        description="clear: within every limit, no singular stretch; evasion: within every limit, with singular "
        "stretches the singularity evader handles; outside_limits: a row breaks a limit"
    )
    singular_s: list[list[float]] = Field(description="the singular stretches as [start, end] times [s]")
    within_limits: bool = Field(description="every row inside the actuator ranges and joint limits")
    omega_min_deg: float = Field(description="smallest Omega_min over the table [deg]")
    det_jd_min: float = Field(description="smallest |det J_D| over the table")
    singular_rows: list[list[int]] = Field(
        description="1-based [first, last] rows with Omega_min < 2 deg or |det J_D| < 0.015"
    )
    max_speed: list[float] = Field(description="largest |finite difference| / dt per DOF [m/s, m/s, rad/s, rad/s]")
    problems: list[str]
    predicted: dict[str, Any] | None = Field(
        default=None,
        description="profiles with singular stretches: the rehearsal on the simulated robot (backend.prediction):"
        " status pending/done/failed, omega_min_deg_min, delta_q_max_m, evader_active_s, diverged",
    )
    motion: MotionFigures | None = Field(
        default=None, description="what the table asks of the robot (None for profiles stored before the check)"
    )
    notes: list[str] = Field(default=[], description="what the upload did to the table, e.g. resampled to 10 ms")


class ProfilePublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    version: int
    patient_id: int | None
    rows: int
    duration_s: float = Field(description="(rows - 1) * dt_s")
    dt_s: float
    has_force: bool
    feasibility: Feasibility
    created_by: int | None
    created_at: datetime
    retired_at: datetime | None = Field(default=None, description="set once retired (DELETE)")


class ProfilesPublic(BaseModel):
    data: list[ProfilePublic]
    count: int


class ProfileTable(BaseModel):
    kind: str
    columns: list[str]
    dt_s: float
    rows: list[list[float]]


class ProfilePlot(BaseModel):
    t: list[float]
    xm: list[float]
    zm: list[float]
    theta: list[float]
    psi: list[float]
    force: dict[str, list[float]] | None
    omega_min_deg: list[float]
    det_jd: list[float]
    singular_rows: list[list[int]]


class ProfileCheck(BaseModel):
    """An upload checked and plotted, not stored (``POST /profiles/check``)."""

    rows: int
    dt_s: float
    duration_s: float
    has_force: bool
    feasibility: Feasibility
    plot: ProfilePlot
