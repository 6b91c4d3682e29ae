"""Login response."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel


class Token(BaseModel):
    """A bearer token: send ``Authorization: Bearer <access_token>`` until ``expires_at`` (UTC)."""

    access_token: str
    token_type: str = "bearer"
    expires_at: datetime
