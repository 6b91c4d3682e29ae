"""Collects the resource routers mounted under ``/api/v1``."""

from __future__ import annotations

from fastapi import APIRouter

from backend.api.routes import audit, auth, config, patients, profiles, rehearsals, robots, schedules, sessions, users

api_router = APIRouter()
api_router.include_router(auth.router)
api_router.include_router(users.router)
api_router.include_router(patients.router)
api_router.include_router(profiles.router)
api_router.include_router(schedules.router)
api_router.include_router(sessions.router)
api_router.include_router(rehearsals.router)
api_router.include_router(robots.router)
api_router.include_router(config.router)
api_router.include_router(audit.router)
