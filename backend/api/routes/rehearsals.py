"""Rehearsals: a therapist runs a profile on the simulated robot with a simulated patient and reads the
result (stability, Omega_min, evader engagement) before booking a real session."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, status

from backend.crud import profiles as crud
from backend.crud.errors import Invalid
from backend.deps import ReaderUser, SessionDep, TherapistUser
from backend.rehearsal import Busy
from backend.schemas.common import Id
from backend.schemas.rehearsals import RehearsalCreate, RehearsalPublic

router = APIRouter(tags=["rehearsals"])


@router.post("/profiles/{profile_id}/rehearsals", status_code=status.HTTP_202_ACCEPTED)
def create_rehearsal(
    request: Request, db: SessionDep, _: TherapistUser, profile_id: Id, body: RehearsalCreate
) -> RehearsalPublic:
    """Queue a simulated run; poll ``GET /rehearsals/{id}``. 429 when too many are waiting."""
    p = crud.get_profile(db, profile_id)
    position = crud.table(p, "position")
    force = crud.table(p, "force") if p.force is not None else None
    try:
        job = request.app.state.rehearsals.submit(p.id, position, force, p.dt_s, body.patient, body.evader, body.seed)
    except ValueError as exc:
        raise Invalid("patient", f"patient: {exc}") from None
    except Busy as exc:
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS, str(exc)) from None
    return RehearsalPublic(**job.public())


@router.get("/rehearsals/{rehearsal_id}")
def get_rehearsal(request: Request, _: ReaderUser, rehearsal_id: int) -> RehearsalPublic:
    job = request.app.state.rehearsals.get(rehearsal_id)
    if job is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"rehearsal {rehearsal_id} not found (or expired)")
    return RehearsalPublic(**job.public())
