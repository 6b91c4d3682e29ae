"""Sessions: a schedule run on its robot, and the stored lines of its log."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict, Field

from backend.schemas.common import Id


class SessionCreate(BaseModel):
    schedule_id: Id


class SessionPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    schedule_id: int
    robot: str
    session_key: str
    state: str
    outcome: str | None
    fault: str | None
    started_at: datetime
    ended_at: datetime | None
    ticks_stored: int
    record_complete: bool | None = Field(
        description="null while running; true: every tick of the core's closed log is stored; false: see record_note"
    )
    record_note: str | None = Field(description="why the record is incomplete (core restarted, log not written)")


class SessionsPublic(BaseModel):
    data: list[SessionPublic]
    count: int


class CommandReply(BaseModel):
    session: SessionPublic
    reply: dict = Field(description="the core's reply: ok, state, reason")
    recorded: bool = Field(
        default=True,
        description="whether the command is in the database yet (the core obeys first; a slow database is not "
        "waited for, and ``session`` is then the last one known with the core's state)",
    )


class TicksPublic(BaseModel):
    columns: list[str]
    start: int
    rows: list[list[str]]


Pair = list[float | None]
"""[min, max] of one DOF (m or rad); None without a finite sample."""
PerDof = list[float | None]
"""One value per DOF xm, zm, theta, psi (m, m, rad, rad); None without a finite sample."""


class SessionSummary(BaseModel):
    """A session's figures from its stored ticks; every figure is None for a session without ticks."""

    session_id: int
    ticks: int
    duration_s: float | None = Field(description="first tick to the end of the last [s]")
    outcome: str | None
    rom: dict[str, Pair] | None = Field(description="per DOF [min, max] of the measured pose y (m, m, rad, rad)")
    rom_range: PerDof | None = Field(description="per DOF max - min of y (m, m, rad, rad)")
    force_peak_n: float | None = Field(description="peak |(wrench fx, fy, fz)| [N]")
    force_mean_n: float | None = Field(description="mean |(wrench fx, fy, fz)| [N]")
    torque_peak_nm: float | None = Field(description="peak |(wrench mx, my, mz)| [N·m]")
    evader_time_s: float | None = Field(description="ticks with the evader active times the tick period [s]")
    evader_entries: int | None = Field(description="times the evader became active")
    sing_pin_time_s: float | None = Field(description="ticks with the singularity pin times the tick period [s]")
    omega_min_deg_min: float | None = Field(description="least Omega_min [deg]")
    det_jd_min: float | None = Field(description="least |det J_D|")
    tracking_rms: PerDof | None = Field(description="RMS of y - y_ref over the ticks with a reference")
    tracking_max: PerDof | None = Field(description="max |y - y_ref| over the ticks with a reference")


class SessionSeries(BaseModel):
    """At most ``points`` samples of a session for history plots, one per bucket of ceil(N / points) ticks:
    ``t_s``, ``y``, ``y_ref`` at the bucket's first tick, the other signals at its worst tick (least
    Omega_min and |det J_D|, any evader, largest |F| and |y - y_ref|). None where a tick had no value."""

    t_s: list[float] = Field(description="[s]")
    omega_min_deg: list[float | None] = Field(description="[deg]")
    det_jd: list[float | None]
    evader_active: list[bool]
    y: dict[str, list[float | None]] = Field(description="measured pose by DOF (m, m, rad, rad)")
    y_ref: dict[str, list[float | None]] = Field(description="reference pose by DOF (m, m, rad, rad)")
    force_n: list[float | None] = Field(description="|(wrench fx, fy, fz)| [N]")
    tracking_err: list[PerDof] = Field(description="y - y_ref per sample (m, m, rad, rad)")
