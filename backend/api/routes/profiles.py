"""Exercise profiles: therapists upload and retire, any role reads. A profile's tables are immutable: there is
no PATCH or PUT, uploading the same ``name`` again stores the next version, and DELETE retires (hides from
lists and booking, kept for the sessions that used it)."""

from __future__ import annotations

from typing import Annotated, Literal

import anyio
from fastapi import APIRouter, File, Form, Query, Request, UploadFile, status
from sqlalchemy import Connection, Row

from backend import feasibility as feas
from backend import prediction
from backend.crud import profiles as crud
from backend.crud.errors import TooLarge
from backend.deps import ReaderUser, SessionDep, TherapistUser, in_thread
from backend.plot_points import PlotCache
from backend.profile_cache import ProfileCache
from backend.schemas.common import DB_INT_MAX, Id
from backend.schemas.profiles import (
    Feasibility,
    ProfileCheck,
    ProfilePlot,
    ProfilePublic,
    ProfilesPublic,
    ProfileTable,
)
from controlcore.profiles import FORCE_COLUMNS, POSE_COLUMNS
from db.models import Profile

router = APIRouter(prefix="/profiles", tags=["profiles"])

MAX_UPLOAD_BYTES = 8 * 1024 * 1024
"""Largest accepted table file (each of position and force); above it: 413 naming the field."""
MAX_UPLOAD_REQUEST_BYTES = 2 * MAX_UPLOAD_BYTES + 64 * 1024
"""The upload's whole body (both files and the form's fields): the API's 1 MB cap does not apply to it."""


async def _read(field: str, upload: UploadFile) -> bytes:
    raw = await upload.read(MAX_UPLOAD_BYTES + 1)
    if len(raw) > MAX_UPLOAD_BYTES:
        raise TooLarge(field, MAX_UPLOAD_BYTES)
    return raw


def public(p: Profile | Row, has_force: bool) -> ProfilePublic:
    """From the ORM instance just stored, or a row of ``crud.describe_profiles``."""
    return ProfilePublic(
        id=p.id,
        name=p.name,
        version=p.version,
        patient_id=p.patient_id,
        rows=p.rows,
        duration_s=crud.duration_s(p),
        dt_s=p.dt_s,
        has_force=has_force,
        feasibility=Feasibility.model_validate(feas.complete(p.feasibility, p.dt_s)),
        created_by=p.created_by,
        created_at=p.created_at,
        retired_at=p.retired_at,
    )


def _page(
    conn: Connection,
    cache: ProfileCache,
    name: str | None,
    patient_id: int | None,
    skip: int,
    limit: int,
    retired: bool,
) -> ProfilesPublic:
    ids, count = crud.list_profiles(conn, name, patient_id, skip, limit, retired)
    found = {i: p for i in ids if (p := cache.get(i)) is not None}
    if missing := [i for i in ids if i not in found]:
        for row in crud.describe_profiles(conn, missing):
            found[row.id] = described = public(row, row.has_force)
            cache.put(described)  # the page is built from ``found``: an eviction meanwhile loses nothing
    return ProfilesPublic(data=[found[i] for i in ids], count=count)


def _one(conn: Connection, profile_id: int) -> ProfilePublic:
    row = crud.describe_profile(conn, profile_id)
    return public(row, row.has_force)


# The two descriptions are ``async``: a list is one hop to the thread pool (``deps.in_thread``) for the
# page's ids, a profile described before none (``backend.profile_cache``).
@router.get("")
async def list_profiles(
    request: Request,
    _: ReaderUser,
    name: Annotated[str | None, Query(max_length=128, description="exact name: all its versions")] = None,
    patient_id: Annotated[Id | None, Query()] = None,
    skip: Annotated[int, Query(ge=0, le=DB_INT_MAX)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    retired: Annotated[bool, Query(description="include retired profiles")] = False,
) -> ProfilesPublic:
    return await in_thread(request, _page, request.app.state.profile_cache, name, patient_id, skip, limit, retired)


@router.post("", status_code=status.HTTP_201_CREATED, max_body_size=MAX_UPLOAD_REQUEST_BYTES)
async def create_profile(
    request: Request,
    session: SessionDep,
    user: TherapistUser,
    name: Annotated[str, Form(min_length=1, max_length=128, pattern=r"^\S(.*\S)?$", description="no outer blanks")],
    position: Annotated[UploadFile, File(description="xm zm theta psi [m m rad rad]: lab text or CSV")],
    force: Annotated[UploadFile | None, File(description="f_xm f_zm m_theta m_psi [N N N·m N·m]")] = None,
    dt_s: Annotated[float, Form(gt=0, le=1.0, description="control period [s]")] = 0.01,
    patient_id: Annotated[Id | None, Form()] = None,
) -> ProfilePublic:
    """Multipart form. 422 naming the field (and row/column) for a bad table, 413 above 8 MB per file. A
    profile with singular stretches is rehearsed in the background (``feasibility.predicted``)."""
    position_raw = await _read("position", position)
    force_raw = await _read("force", force) if force is not None else None
    p = await anyio.to_thread.run_sync(
        crud.create_profile, session, user, name, position_raw, force_raw, dt_s, patient_id
    )
    if p.feasibility["verdict"] == "evasion":  # rehearsed in the background: feasibility.predicted
        st = request.app.state
        f = crud.table(p, "force") if p.force is not None else None
        prediction.start(st.rehearsals, st.sessionmaker, st.profile_cache, p.id, crud.table(p, "position"), f, dt_s)
    return public(p, p.force is not None)


def _check(position_raw: bytes, force_raw: bytes | None, dt_s: float) -> ProfileCheck:
    y, f, report = crud.tables(position_raw, force_raw, dt_s)
    return ProfileCheck(
        rows=len(y),
        dt_s=dt_s,
        duration_s=(len(y) - 1) * dt_s,
        has_force=f is not None,
        feasibility=Feasibility.model_validate(report),
        plot=ProfilePlot.model_validate(crud.plot_tables(y, f, dt_s, report["singular_rows"])),
    )


@router.post("/check", max_body_size=MAX_UPLOAD_REQUEST_BYTES)
async def check_profile(
    _: TherapistUser,
    position: Annotated[UploadFile, File(description="as for POST /profiles")],
    force: Annotated[UploadFile | None, File()] = None,
    dt_s: Annotated[float, Form(gt=0, le=1.0, description="control period [s]")] = 0.01,
) -> ProfileCheck:
    """The upload's check and plots without storing anything: the preview before "Save" (POST /profiles).
    The same 422/413 as the upload."""
    position_raw = await _read("position", position)
    force_raw = await _read("force", force) if force is not None else None
    return await anyio.to_thread.run_sync(_check, position_raw, force_raw, dt_s)


@router.get("/{profile_id}")
async def get_profile(request: Request, _: ReaderUser, profile_id: Id) -> ProfilePublic:
    cache: ProfileCache = request.app.state.profile_cache
    described = cache.get(profile_id)
    if described is None:
        described = await in_thread(request, _one, profile_id)
        cache.put(described)
    return described


@router.delete("/{profile_id}")
def retire_profile(request: Request, session: SessionDep, user: TherapistUser, profile_id: Id) -> ProfilePublic:
    """Retire the profile: hidden from lists and booking, still readable (and its sessions with it)."""
    p = crud.retire_profile(session, user, profile_id)
    request.app.state.profile_cache.forget(p.id)
    return public(p, p.force is not None)


@router.get("/{profile_id}/table")
def get_table(
    session: SessionDep,
    _: ReaderUser,
    profile_id: Id,
    kind: Annotated[Literal["position", "force"], Query()] = "position",
) -> ProfileTable:
    p = crud.get_profile(session, profile_id)
    columns = POSE_COLUMNS if kind == "position" else FORCE_COLUMNS
    return ProfileTable(kind=kind, columns=list(columns), dt_s=p.dt_s, rows=crud.table(p, kind).tolist())


@router.get("/{profile_id}/plot")
def get_plot(request: Request, session: SessionDep, _: ReaderUser, profile_id: Id) -> ProfilePlot:
    """Every series cut to at most 2000 points, each bucket's min and max kept (``backend.plot_points``)."""
    cache: PlotCache[ProfilePlot] = request.app.state.plot_cache
    return cache.get_or_make(profile_id, lambda: ProfilePlot(**crud.plot(crud.get_profile(session, profile_id))))
