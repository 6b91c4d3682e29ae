"""The dashboard's configuration."""

from __future__ import annotations

from pydantic import BaseModel, Field


class ClientConfig(BaseModel):
    viewer_url: str | None = Field(description="the live 3D view to embed, or null")
    robots: list[str]
    omega_lim_deg: float = Field(description="Omega_lim of the evader, in deg")
    det_jd_lim: float = Field(description="|det J_D|_lim of the evader")
