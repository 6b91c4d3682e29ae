"""Shared validation helpers: messages name the field so a 422 reads well."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any

from annotated_types import Interval
from pydantic import AfterValidator, AwareDatetime

DB_INT_MAX = 2**31 - 1
"""The largest value of an INTEGER column on both databases (PostgreSQL's int4; SQLite's are wider). An id
or an offset beyond it names no row, and the drivers refuse to send it (it was a 500): such input is a 422."""

Id = Annotated[int, Interval(ge=1, le=DB_INT_MAX)]
"""A row id, in a path, a query or a body."""


def _in_utc(v: datetime) -> datetime:
    try:
        return v.astimezone(UTC)
    except OverflowError:  # e.g. 9999-12-31T23:00-05:00: the databases store UTC (it was a 500)
        raise ValueError("out of range: it must fall within the years 1 to 9999 in UTC") from None


UtcDatetime = Annotated[AwareDatetime, AfterValidator(_in_utc)]
"""An ISO 8601 time with an offset, converted to UTC."""


def not_null(value: Any, field: str) -> Any:
    """Refuse an explicit ``null`` for a field that may only be omitted (PATCH bodies)."""
    if value is None:
        raise ValueError(f"{field} may be omitted but not null")
    return value
