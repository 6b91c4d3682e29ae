"""Paged lists: a page of rows and how many rows match in all."""

from __future__ import annotations

from sqlalchemy import Connection, Select, func, select
from sqlalchemy.orm import Session


def total(session: Session | Connection, q: Select, skip: int, limit: int, page_rows: int) -> int:
    """How many rows ``q`` matches in all, given its page at ``skip`` of ``page_rows`` rows (at most
    ``limit``). A page shorter than ``limit`` that is not past the end is the last one, so the total is
    ``skip + page_rows`` and no COUNT query is needed (most lists fit in one page); otherwise the database
    counts."""
    if page_rows < limit and (page_rows > 0 or skip == 0):
        return skip + page_rows
    return session.scalar(select(func.count()).select_from(q.subquery())) or 0
