"""A session's stored ticks as arrays, and what the clinic reads from them: the summary of a session, the
decimated series of its history plots and a patient's trends.

The ticks are ``SessionTick.line`` CSV text (``controlcore.wire.LOG_COLUMNS``); every column but ``state`` is
numeric (``nan`` where the core had no value). Units are the wire's: m, rad, N, N·m, s; ``_deg`` columns are
degrees.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import select
from sqlalchemy.orm import Session as DbSession

from backend.crud.patients import get_patient
from backend.crud.sessions import get_session
from controlcore.wire import LOG_COLUMNS, LOG_FIELDS
from db.models import Schedule, Session, SessionTick

DOFS = ("xm", "zm", "theta", "psi")
"""The four degrees of freedom of the pose y (m, m, rad, rad)."""
NOMINAL_DT_S = 0.01
"""The core's control period [s], the tick period of a session with fewer than two ticks."""

STATE_COLUMN = LOG_COLUMNS.index("state")
GROUPS: dict[str, tuple[str, ...]] = {name: cols for name, cols in LOG_FIELDS if name != "state"}
"""The numeric columns by StateMessage field, in LOG_COLUMNS order (each group is contiguous)."""
ANALYSIS = ("t_s", "y_ref", "y", "omega_min_deg", "det_jd", "evader_active", "sing_pin", "wrench")
"""The groups the summary, the series and the report read: 19 of the 49 numeric columns, parsed in about
half the time of all of them."""

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Record:
    """A session's ticks in seq order: ``numeric`` is (N, len(columns)) float64 over ``columns`` (the parsed
    numeric LOG_COLUMNS, in their order), ``state`` the (N,) core states."""

    session_id: int
    outcome: str | None
    columns: tuple[str, ...]
    numeric: Array
    state: NDArray[np.str_]

    def __len__(self) -> int:
        return len(self.numeric)

    def group(self, name: str) -> Array:
        """The columns of GROUPS[name]: (N,) for a one-column group, else (N, k) (a view). ValueError for a
        group that was not parsed."""
        cols = GROUPS[name]
        first = self.columns.index(cols[0])
        return self.numeric[:, first] if len(cols) == 1 else self.numeric[:, first : first + len(cols)]


def stored_lines(db: DbSession, session_id: int) -> list[str]:
    """The session's tick lines in seq order (404 for an unknown session). A line without one cell per
    LOG_COLUMNS is a corrupted row: ValueError naming its position."""
    get_session(db, session_id)
    q = select(SessionTick.line).where(SessionTick.session_id == session_id).order_by(SessionTick.seq)
    lines = list(db.scalars(q))
    commas = len(LOG_COLUMNS) - 1
    for i, ln in enumerate(lines):
        if ln.count(",") != commas:
            raise ValueError(f"session {session_id}: stored tick {i} does not have {len(LOG_COLUMNS)} cells")
    return lines


def parse(session_id: int, outcome: str | None, lines: list[str], groups: Iterable[str] = tuple(GROUPS)) -> Record:
    """One ``np.loadtxt`` over the lines for the numeric columns of ``groups`` (default: all); ``state`` split
    off each line apart."""
    wanted = {c for g in groups for c in GROUPS[g]}
    usecols = [i for i, c in enumerate(LOG_COLUMNS) if c in wanted]
    columns = tuple(LOG_COLUMNS[i] for i in usecols)
    if lines:
        numeric = np.loadtxt(lines, delimiter=",", usecols=usecols, dtype=np.float64, ndmin=2)
        state = np.array([ln.split(",", STATE_COLUMN + 1)[STATE_COLUMN] for ln in lines])
    else:
        numeric = np.empty((0, len(columns)))
        state = np.array([], dtype=np.str_)
    return Record(session_id, outcome, columns, numeric, state)


def load(db: DbSession, session_id: int, groups: Iterable[str] = tuple(GROUPS)) -> Record:
    s = get_session(db, session_id)
    return parse(s.id, s.outcome, stored_lines(db, session_id), groups)


# ---------------------------------------------------------------- summary
def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _finite(a: Array) -> Array:
    return a[np.isfinite(a)]


def period_s(t_s: Array) -> float:
    """The tick period [s]: the mean t_s step over the session, NOMINAL_DT_S below two ticks. The mean, not
    the median: t_s is written with 9 significant digits, so on a core clock far from 0 single steps are
    quantised while the span over many ticks stays exact to one quantum."""
    span = float(t_s[-1] - t_s[0]) if len(t_s) >= 2 else math.nan
    return span / (len(t_s) - 1) if math.isfinite(span) and span > 0 else NOMINAL_DT_S


def rising_edges(active: Array) -> int:
    """Inactive-to-active transitions; a session that starts active counts one (it entered before tick 0)."""
    on = active > 0.5
    return int(np.count_nonzero(on[1:] & ~on[:-1]) + (1 if len(on) and on[0] else 0))


def _norm3(a: Array) -> Array:
    return np.sqrt(np.einsum("ij,ij->i", a, a))


def tracking_error(record: Record) -> Array:
    """y - y_ref (N, 4) [m, m, rad, rad]; nan where the tick had no reference."""
    return record.group("y") - record.group("y_ref")


SUMMARY_NULLS = (
    "duration_s",
    "rom",
    "rom_range",
    "force_peak_n",
    "force_mean_n",
    "torque_peak_nm",
    "evader_time_s",
    "evader_entries",
    "sing_pin_time_s",
    "omega_min_deg_min",
    "det_jd_min",
    "tracking_rms",
    "tracking_max",
)


def summary(record: Record) -> dict[str, Any]:
    """The session's figures (contract ``GET /sessions/{id}/summary``), from the measured pose y:

    - ``duration_s``: first tick to the end of the last one [s]; ``rom``: per DOF [min, max] of y and
      ``rom_range`` max - min [m, m, rad, rad];
    - ``force_peak_n`` / ``force_mean_n``: |(wrench fx, fy, fz)| [N]; ``torque_peak_nm``: |(mx, my, mz)| [N·m];
    - ``evader_time_s`` / ``sing_pin_time_s``: active ticks times the tick period [s]; ``evader_entries``:
      its rising edges;
    - ``omega_min_deg_min`` [deg]; ``det_jd_min``: min |det J_D|;
    - ``tracking_rms`` / ``tracking_max``: RMS and max |y - y_ref| per DOF over the ticks with a reference.

    A figure without a finite sample is None; a session without ticks has ticks 0 and every figure None.
    """
    out: dict[str, Any] = {"session_id": record.session_id, "ticks": len(record), "outcome": record.outcome}
    if not len(record):
        return out | dict.fromkeys(SUMMARY_NULLS)
    t = record.group("t_s")
    dt = period_s(t)
    y = record.group("y")
    lo = [_num(np.min(c)) if len(c := _finite(y[:, d])) else None for d in range(4)]
    hi = [_num(np.max(c)) if len(c := _finite(y[:, d])) else None for d in range(4)]
    wrench = record.group("wrench")
    force = _finite(_norm3(wrench[:, :3]))
    torque = _finite(_norm3(wrench[:, 3:]))
    err = tracking_error(record)
    rms, peak = [], []
    for d in range(4):
        e = _finite(err[:, d])
        rms.append(_num(np.sqrt(np.mean(e * e))) if len(e) else None)
        peak.append(_num(np.max(np.abs(e))) if len(e) else None)
    omega = _finite(record.group("omega_min_deg"))
    det = _finite(np.abs(record.group("det_jd")))
    ev = record.group("evader_active")
    return out | {
        "duration_s": _num(t[-1] - t[0] + dt),
        "rom": {d: [lo[i], hi[i]] for i, d in enumerate(DOFS)},
        "rom_range": [None if a is None or b is None else b - a for a, b in zip(lo, hi, strict=True)],
        "force_peak_n": _num(force.max()) if len(force) else None,
        "force_mean_n": _num(force.mean()) if len(force) else None,
        "torque_peak_nm": _num(torque.max()) if len(torque) else None,
        "evader_time_s": int(np.count_nonzero(ev > 0.5)) * dt,
        "evader_entries": rising_edges(ev),
        "sing_pin_time_s": int(np.count_nonzero(record.group("sing_pin") > 0.5)) * dt,
        "omega_min_deg_min": _num(omega.min()) if len(omega) else None,
        "det_jd_min": _num(det.min()) if len(det) else None,
        "tracking_rms": rms,
        "tracking_max": peak,
    }


# ---------------------------------------------------------------- series
def _bucket_argmax(score: Array, k: int) -> NDArray[np.intp]:
    """Per bucket of ``k`` consecutive rows, the row of the highest score (nan never wins; an all-nan bucket
    gives its first row)."""
    n = len(score)
    buckets = -(-n // k)
    padded = np.full(buckets * k, -np.inf)
    padded[:n] = np.where(np.isnan(score), -np.inf, score)
    return np.arange(buckets) * k + padded.reshape(buckets, k).argmax(axis=1)


def decimated(record: Record, points: int) -> dict[str, Array]:
    """At most ``points`` samples, one per bucket of k = ceil(N / points) ticks. ``t_s``, ``y`` and ``y_ref``
    are the bucket's first tick; the safety and effort signals keep the bucket's worst tick so a short dip
    or peak survives: least ``omega_min_deg``, least |``det_jd``| (signed), any ``evader_active``, largest
    ``force_n`` (|F| [N]) and, per DOF, largest |``tracking_err``| (signed, [m, m, rad, rad])."""
    k = max(1, math.ceil(len(record) / points))
    first = np.arange(0, len(record), k)
    omega = record.group("omega_min_deg")
    det = record.group("det_jd")
    force = _norm3(record.group("wrench")[:, :3])
    err = tracking_error(record)
    ev = record.group("evader_active")
    return {
        "t_s": record.group("t_s")[first],
        "omega_min_deg": omega[_bucket_argmax(-omega, k)],
        "det_jd": det[_bucket_argmax(-np.abs(det), k)],
        "evader_active": ev[_bucket_argmax(ev, k)] > 0.5,
        "y": record.group("y")[first],
        "y_ref": record.group("y_ref")[first],
        "force_n": force[_bucket_argmax(force, k)],
        "tracking_err": np.stack([err[_bucket_argmax(np.abs(err[:, d]), k), d] for d in range(4)], axis=1),
    }


def _nullable(a: Array) -> list:
    """A float array as (nested) lists, None where it is not finite (JSON has no NaN)."""
    out = a.astype(object)
    out[~np.isfinite(a)] = None
    return out.tolist()


def series(record: Record, points: int) -> dict[str, Any]:
    """The decimated history (contract ``GET /sessions/{id}/series``): ``y`` and ``y_ref`` by DOF,
    ``tracking_err`` one [4] list per sample; see ``decimated`` for the units and the bucket rule."""
    d = decimated(record, points)
    return {
        "t_s": d["t_s"].tolist(),
        "omega_min_deg": _nullable(d["omega_min_deg"]),
        "det_jd": _nullable(d["det_jd"]),
        "evader_active": d["evader_active"].tolist(),
        "y": {dof: _nullable(d["y"][:, i]) for i, dof in enumerate(DOFS)},
        "y_ref": {dof: _nullable(d["y_ref"][:, i]) for i, dof in enumerate(DOFS)},
        "force_n": _nullable(d["force_n"]),
        "tracking_err": _nullable(d["tracking_err"]),
    }


# ---------------------------------------------------------------- trends
def patient_sessions(db: DbSession, patient_id: int) -> list[Session]:
    """The patient's sessions (through their schedules), oldest first (404 for an unknown patient)."""
    get_patient(db, patient_id)
    q = (
        select(Session)
        .join(Schedule, Schedule.id == Session.schedule_id)
        .where(Schedule.patient_id == patient_id)
        .order_by(Session.started_at, Session.id)
    )
    return list(db.scalars(q))


def trends(db: DbSession, patient_id: int) -> list[dict[str, Any]]:
    """Each of the patient's sessions, oldest first: its summary plus ``started_at``."""
    out: list[dict[str, Any]] = []
    for s in patient_sessions(db, patient_id):
        record = parse(s.id, s.outcome, stored_lines(db, s.id), ANALYSIS)
        out.append(summary(record) | {"started_at": s.started_at})
    return out
