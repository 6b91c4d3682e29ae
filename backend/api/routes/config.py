"""What the dashboard needs to know about this installation."""

from __future__ import annotations

from fastapi import APIRouter

from backend.deps import ReaderUser, SettingsDep
from backend.schemas.config import ClientConfig
from controlcore.evader import EvaderParams

router = APIRouter(tags=["config"])


@router.get("/config")
def client_config(settings: SettingsDep, _: ReaderUser) -> ClientConfig:
    limits = EvaderParams()
    return ClientConfig(
        viewer_url=settings.viewer_url,
        robots=settings.robot_ids,
        omega_lim_deg=limits.omega_lim_deg,
        det_jd_lim=limits.det_lim,
    )
