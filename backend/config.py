"""The one ``Settings`` class: built once at start (environment ``GENU_*``) and passed down.

Nothing below ``create_app`` or the CLI reads the environment.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


def default_data_dir() -> Path:
    """``$XDG_DATA_HOME/genu``, or ``~/.local/share/genu`` when XDG_DATA_HOME is unset or empty."""
    xdg = os.environ.get("XDG_DATA_HOME")
    return (Path(xdg) if xdg else Path.home() / ".local" / "share") / "genu"


def default_database_url() -> str:
    """SQLite in the user's data directory."""
    return f"sqlite:///{default_data_dir() / 'genu.db'}"


class Settings(BaseSettings):
    """Configuration of the clinic service (env vars ``GENU_DATABASE_URL``, ``GENU_TOKEN_TTL_S``,
    ``GENU_ZENOH_CONNECT``, ``GENU_ZENOH_MODE``, ``GENU_ZENOH_CREDENTIALS``, ``GENU_ROBOT``, ``GENU_ROBOTS``,
    ``GENU_VIEWER_URL``)."""

    model_config = SettingsConfigDict(env_prefix="GENU_", extra="ignore")

    database_url: str = Field(
        default_factory=default_database_url,
        description="SQLAlchemy URL: sqlite:///path or postgresql+psycopg://user:pw@host:port/db",
    )
    token_ttl_s: int = Field(default=8 * 3600, ge=60, le=30 * 86400, description="bearer token lifetime, in s")
    zenoh_connect: str = Field(
        default="tcp/127.0.0.1:7447", description="Zenoh endpoints of the control core(s), comma-separated"
    )
    zenoh_mode: Literal["client", "peer"] = Field(default="peer", description="Zenoh mode (peer: multicast off)")
    zenoh_credentials: Path | None = Field(
        default=None, description="a user:password file: the backend's Zenoh identity (none: no authentication)"
    )
    robot: str = Field(
        default="genu1", min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._-]+$", description="robot for /healthz"
    )
    robots: str = Field(
        default="",
        pattern=r"^[A-Za-z0-9._,-]*$",
        description="the clinic's robots, comma-separated (the dashboard's choice); empty: GENU_ROBOT alone",
    )
    viewer_url: str | None = Field(
        default=None, pattern=r"^https?://\S+$", description="the live 3D view (genu viewer) the dashboard embeds"
    )

    @property
    def robot_ids(self) -> list[str]:
        ids = [r.strip() for r in self.robots.split(",") if r.strip()]
        return ids or [self.robot]

    @property
    def zenoh_endpoints(self) -> list[str]:
        return [e.strip() for e in self.zenoh_connect.split(",") if e.strip()]

    @field_validator("database_url")
    @classmethod
    def _normalise_url(cls, v: str) -> str:
        v = v.strip()
        for prefix in ("postgres://", "postgresql://"):
            if v.startswith(prefix):
                return "postgresql+psycopg://" + v[len(prefix) :]
        if v.startswith(("sqlite://", "postgresql+psycopg://")):
            return v
        raise ValueError("must start with sqlite:// or postgresql+psycopg:// (postgresql:// is accepted)")
