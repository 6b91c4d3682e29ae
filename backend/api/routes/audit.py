"""The audit trail (admin only), newest first."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from backend.crud import audit as crud
from backend.deps import AdminUser, SessionDep
from backend.schemas.audit import AuditList, AuditPublic
from backend.schemas.common import DB_INT_MAX, Id

router = APIRouter(prefix="/audit", tags=["audit"])


@router.get("")
def list_audit(
    session: SessionDep,
    _: AdminUser,
    entity: Annotated[str | None, Query(description="user, patient, profile or schedule")] = None,
    entity_id: Annotated[Id | None, Query()] = None,
    skip: Annotated[int, Query(ge=0, le=DB_INT_MAX)] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> AuditList:
    rows, count = crud.list_entries(session, entity, entity_id, skip, limit)
    return AuditList(data=[AuditPublic.model_validate(r) for r in rows], count=count)
