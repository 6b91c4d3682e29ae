"""Rehearsals on the simulated robot."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field


class RehearsalCreate(BaseModel):
    patient: str = Field(
        default="leg",
        min_length=1,
        max_length=200,
        description="simulated patient: none | leg | push:DOF=PEAK@START-END (N or N·m, s), comma-separated",
    )
    evader: bool = Field(default=True, description="the singularity evader and sing_pin on")
    seed: int = Field(default=0, ge=0, le=2**31 - 1, description="the simulated sensors' noise seed")


class RehearsalPublic(BaseModel):
    id: int
    profile_id: int
    patient: str
    evader: bool
    seed: int
    status: Literal["queued", "running", "done", "failed"]
    progress: float = Field(description="0-1")
    error: str | None
    result: dict[str, Any] | None = Field(description="the run's metrics (controlcore.experiment.metrics)")
    series: dict[str, list] | None = Field(description="t_s, omega_min_deg, det_jd, evader_active, decimated")
    place: int | None = Field(default=None, description="1-based place in the queue while queued, else null")
