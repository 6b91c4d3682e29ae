"""Shared validation helpers: messages name the field so a 422 reads well."""

from __future__ import annotations

from typing import Any


def not_null(value: Any, field: str) -> Any:
    """Refuse an explicit ``null`` for a field that may only be omitted (PATCH bodies)."""
    if value is None:
        raise ValueError(f"{field} may be omitted but not null")
    return value
