"""Exercise profiles: parsed, checked and stored in one transaction, immutable afterwards.

Uploading a name again stores version N+1; nothing updates or deletes a profile's tables.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy import Connection, Row, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend import feasibility as feas
from backend import plot_points
from backend.crud import audit, pages
from backend.crud.errors import Conflict, Invalid, NotFound
from controlcore.motion_limits import CORE_PERIOD_S, resample_to_period
from db.base import utcnow
from db.models import Patient, Profile

VERSION_RETRIES = 3
# A profile's description leaves its tables in the database: rows x 4 float64 each (150 KB for the lab's T1),
# which neither the list nor the description shows, and which PostgreSQL sends as hex text: loading them
# made GET /profiles of 20 T1 profiles about 20 ms of server time on PostgreSQL, against 3 ms without.
_T = Profile.__table__
_DESCRIPTION = (*(c for c in _T.c if c.name not in ("position", "force")), _T.c.force.is_not(None).label("has_force"))


def get_profile(session: Session, profile_id: int) -> Profile:
    profile = session.get(Profile, profile_id)
    if profile is None:
        raise NotFound("profile", profile_id)
    return profile


def describe_profiles(conn: Connection, profile_ids: list[int]) -> list[Row]:
    """The profiles of ``profile_ids`` that exist (in no set order), without their tables, each with
    ``has_force``: whether it has a force table (read without the ORM: see ``patients.list_patients``)."""
    return list(conn.execute(select(*_DESCRIPTION).where(_T.c.id.in_(profile_ids))))


def describe_profile(conn: Connection, profile_id: int) -> Row:
    """The profile without its tables, with ``has_force``."""
    found = describe_profiles(conn, [profile_id])
    if not found:
        raise NotFound("profile", profile_id)
    return found[0]


def list_profiles(
    conn: Connection, name: str | None, patient_id: int | None, skip: int, limit: int, retired: bool = False
) -> tuple[list[int], int]:
    """The ids of a page of profiles ordered by name, then version, and how many match in all (retired ones
    only when ``retired``; the caller describes each one once, ``backend.profile_cache``)."""
    q = select(_T.c.id)
    if not retired:
        q = q.where(_T.c.retired_at.is_(None))
    if name is not None:
        q = q.where(_T.c.name == name)
    if patient_id is not None:
        q = q.where(_T.c.patient_id == patient_id)
    ids = list(conn.scalars(q.order_by(_T.c.name, _T.c.version).offset(skip).limit(limit)))
    return ids, pages.total(conn, q, skip, limit, len(ids))


def snapshot(p: Profile) -> dict[str, Any]:
    return {
        "name": p.name,
        "version": p.version,
        "patient_id": p.patient_id,
        "rows": p.rows,
        "dt_s": p.dt_s,
        "has_force": p.force is not None,
        "ok": p.feasibility["ok"],
    }


def duration_s(p: Profile | Row) -> float:
    """(rows - 1) * dt_s: the first row at t = 0, the last at t = (N - 1) dt."""
    return (p.rows - 1) * p.dt_s


def tables(
    position_raw: bytes, force_raw: bytes | None, dt_s: float
) -> tuple[np.ndarray, np.ndarray | None, dict[str, Any]]:
    """Parse and check both uploads (raises Invalid naming the field); returns the arrays at the core's period
    (``controlcore.motion_limits.CORE_PERIOD_S``, resampled from ``dt_s`` if need be) and the report."""
    resample = feas.check_dt("dt_s", dt_s)
    y = feas.parse("position", position_raw, dt_s)
    feas.check_assemblable("position", y)
    f = None
    if force_raw is not None:
        f = feas.parse("force", force_raw, dt_s, force=True)
        if len(f) != len(y):
            raise Invalid("force", f"force has {len(f)} rows, position has {len(y)}: they must match")
    notes = []
    if resample:
        rows = len(y)
        y = resample_to_period(y, dt_s)
        f = None if f is None else resample_to_period(f, dt_s)
        notes.append(
            f"resampled from {1e3 * dt_s:g} ms to the core's {1e3 * CORE_PERIOD_S:g} ms per row: "
            f"{rows} rows became {len(y)}"
        )
    motion = feas.check_motion("position", y)
    return y, f, feas.feasibility(y, CORE_PERIOD_S) | {"motion": motion, "notes": notes}


def create_profile(
    session: Session,
    actor: audit.Actor,
    name: str,
    position_raw: bytes,
    force_raw: bytes | None,
    dt_s: float,
    patient_id: int | None,
) -> Profile:
    """Validate everything first, then insert the profile and its audit row in one commit."""
    if patient_id is not None and session.get(Patient, patient_id) is None:
        raise Invalid("patient_id", f"patient_id: no patient {patient_id}")
    y, f, report = tables(position_raw, force_raw, dt_s)
    if report["verdict"] == "evasion":
        report = {**report, "predicted": {"status": "pending"}}  # backend.prediction fills it in
    for _ in range(VERSION_RETRIES):
        latest = session.scalar(select(func.max(Profile.version)).where(Profile.name == name)) or 0
        profile = Profile(
            name=name,
            version=latest + 1,
            patient_id=patient_id,
            rows=len(y),
            dt_s=CORE_PERIOD_S,
            position=feas.to_bytes(y),
            force=feas.to_bytes(f) if f is not None else None,
            feasibility=report,
            created_by=actor.id,
        )
        session.add(profile)
        try:
            session.flush()
            audit.record(session, actor, "create", "profile", profile.id, None, snapshot(profile))
            session.commit()
            return profile
        except IntegrityError:  # a concurrent upload took this version: try the next
            session.rollback()
    raise Conflict("name", "too many concurrent uploads of this name, try again")


def retire_profile(session: Session, actor: audit.Actor, profile_id: int) -> Profile:
    """Hide the profile from lists and booking (idempotent); it stays readable for the sessions that used it."""
    p = get_profile(session, profile_id)
    if p.retired_at is None:
        p.retired_at = utcnow()
        audit.record(session, actor, "retire", "profile", p.id, snapshot(p), {"retired_at": p.retired_at.isoformat()})
        session.commit()
    return p


def table(profile: Profile, kind: str) -> np.ndarray:
    if kind == "force":
        if profile.force is None:
            raise NotFound("force table of profile", profile.id)
        return feas.from_bytes(profile.force, profile.rows)
    return feas.from_bytes(profile.position, profile.rows)


def plot(profile: Profile) -> dict[str, Any]:
    """JSON series for the web page: time, the four DOF, force (if any), Omega_min and the singular ranges
    (1-based rows of the whole table); every series cut to ``plot_points.MAX_POINTS``, extremes kept."""
    f = table(profile, "force") if profile.force is not None else None
    return plot_tables(table(profile, "position"), f, profile.dt_s, profile.feasibility["singular_rows"])


def plot_tables(y: np.ndarray, f: np.ndarray | None, dt_s: float, singular_rows: list[list[int]]) -> dict[str, Any]:
    """``plot`` of tables not (yet) stored, as for the upload's check."""
    om, det = plot_points.in_chunks(feas.indices, y)
    k = plot_points.bucket_length(len(y))

    def series(x: np.ndarray, magnitude: bool = False) -> list[float]:
        return plot_points.extremes(x, k, magnitude).tolist()

    out: dict[str, Any] = {
        "t": plot_points.times(len(y), dt_s, k).tolist(),
        **{c: series(y[:, i]) for i, c in enumerate(feas.POSE_COLUMNS)},
        "force": None,
        "omega_min_deg": series(om),
        "det_jd": series(det, magnitude=True),
        "singular_rows": singular_rows,
    }
    if f is not None:
        out["force"] = {c: series(f[:, i]) for i, c in enumerate(feas.FORCE_COLUMNS)}
    return out
