"""Sessions: a schedule run on its robot's core (load + start over Zenoh), the commands forwarded to it,
and the ingestion of the core's session log into ``session_ticks``."""

from __future__ import annotations

import time
from datetime import datetime
from typing import Any

from sqlalchemy import Connection, select, update
from sqlalchemy.orm import Session as DbSession

from backend.core_link import CoreLink, CoreUnreachable
from backend.crud import audit, pages
from backend.crud.errors import Conflict, NotFound
from backend.crud.profiles import table
from backend.crud.schedules import START_EARLY, get_schedule, resample
from controlcore import wire
from db.base import utcnow
from db.models import Profile, Session, SessionTick

FIELDS = ("schedule_id", "robot", "session_key", "state", "outcome")
FORWARDED = ("pause", "resume", "stop", "estop")
_T = Session.__table__


class CoreRefused(Exception):
    """The core answered ``ok: false`` (HTTP 409 with its reason)."""


def session_key(session_id: int, schedule_id: int) -> str:
    return f"s{session_id}-{schedule_id}"


def get_session(db: DbSession, session_id: int) -> Session:
    s = db.get(Session, session_id)
    if s is None:
        raise NotFound("session", session_id)
    return s


def describe_session(conn: Connection, session_id: int, fields: tuple[str, ...]) -> dict[str, Any]:
    """The session's columns ``fields``, read without the ORM (cheaper: see ``patients.list_patients``)."""
    row = conn.execute(select(*(_T.c[f] for f in fields)).where(_T.c.id == session_id)).first()
    if row is None:
        raise NotFound("session", session_id)
    return dict(zip(fields, row, strict=True))


def list_sessions(
    conn: Connection, schedule_id: int | None, skip: int, limit: int, fields: tuple[str, ...]
) -> tuple[list[dict[str, Any]], int]:
    """Ordered by id. The page is of dicts of the columns ``fields``, read without the ORM (cheaper: see
    ``patients.list_patients``)."""
    q = select(_T.c.id)
    if schedule_id is not None:
        q = q.where(_T.c.schedule_id == schedule_id)
    page = q.with_only_columns(*(_T.c[f] for f in fields)).order_by(_T.c.id).offset(skip).limit(limit)
    rows = [dict(zip(fields, row, strict=True)) for row in conn.execute(page)]
    return rows, pages.total(conn, q, skip, limit, len(rows))


def load_request(profile: Profile, params: dict[str, Any], key: str) -> dict[str, Any]:
    """The core's ``load`` payload. ``speed_scale`` is not a controller setting: the tables are resampled
    in time here (``schedules.resample``): the core plays them at its own dt, for duration / speed_scale."""
    speed = float(params.get("speed_scale", 1.0))
    core_params = {"gain_adm": list(params["gain_adm"])} if "gain_adm" in params else {}
    return {
        "session": key,
        "profile": resample(table(profile, "position"), speed).tolist(),
        "force": None if profile.force is None else resample(table(profile, "force"), speed).tolist(),
        "dt_s": profile.dt_s,
        "params": core_params,
    }


def _utc(t: datetime) -> str:
    return t.strftime("%Y-%m-%d %H:%M UTC")


def startable(db: DbSession, schedule_id: int, start: datetime, end: datetime, now: datetime) -> None:
    """Refuse (409 with the reason) a second run of a booking, and a start outside [start - START_EARLY, end)."""
    run = db.execute(
        select(Session.id, Session.outcome).where(Session.schedule_id == schedule_id).order_by(Session.id)
    ).first()
    if run is not None:
        raise Conflict(
            "schedule_id",
            f"schedule {schedule_id} has already been run as session {run.id} ({run.outcome or 'running'}): "
            "one booking is one run, book a repeat",
        )
    if now < start - START_EARLY:
        raise Conflict(
            "schedule_id",
            f"schedule {schedule_id} is booked for {_utc(start)}: its session may start from "
            f"{START_EARLY.seconds // 60} min before, at {_utc(start - START_EARLY)}",
        )
    if now >= end:
        raise Conflict("schedule_id", f"schedule {schedule_id} ended at {_utc(end)} without a run: book it again")


def start_session(db: DbSession, link: CoreLink, actor: audit.Actor, schedule_id: int) -> Session:
    """Load and start the schedule's profile on its robot. The row is committed only once the core has
    started; a refusal raises CoreRefused, no core CoreUnreachable (and nothing is stored)."""
    sched = get_schedule(db, schedule_id)
    if sched.status != "scheduled":
        raise Conflict("schedule_id", f"schedule {schedule_id} is cancelled")
    startable(db, sched.id, sched.start, sched.end, utcnow())
    profile = db.get(Profile, sched.profile_id)
    assert profile is not None
    try:
        s = Session(
            schedule_id=sched.id,
            robot=sched.robot,
            session_key=f"pending-{utcnow().timestamp()}",
            state="loading",
            ticks_stored=0,
            created_by=actor.id,
        )
        db.add(s)
        db.flush()
        s.session_key = session_key(s.id, sched.id)
        req = load_request(profile, sched.params, s.session_key)
        r = link.command(sched.robot, "load", req)
        if not r.get("ok"):
            raise CoreRefused(f"robot {sched.robot!r} refused load: {r.get('reason')}")
        r = link.command(sched.robot, "start")
        if not r.get("ok"):
            raise CoreRefused(f"robot {sched.robot!r} refused start: {r.get('reason')}")
        s.state = r.get("state", "running")
        s.started_at = utcnow()
        audit.record(db, actor, "start", "session", s.id, None, audit.snapshot(s, FIELDS))
        db.commit()
    except Exception:
        db.rollback()
        raise
    return s


def command_target(db: DbSession, session_id: int) -> Session:
    """The session a command is for (404 if none); the command path keeps its robot and key, which never change."""
    return get_session(db, session_id)


def record_command(db: DbSession, actor: audit.Actor, session_id: int, verb: str, state: str) -> Session:
    """After the core has obeyed ``verb``: the session's state (while it has no outcome) and the audit row."""
    s = get_session(db, session_id)
    if s.outcome is None:
        db.execute(update(Session).where(Session.id == s.id).values(state=state))
    audit.record(db, actor, verb, "session", s.id, None, {"state": state})
    db.commit()
    db.refresh(s)
    return s


def ticks(db: DbSession, session_id: int, start: int, limit: int) -> list[str]:
    get_session(db, session_id)
    q = (
        select(SessionTick.line)
        .where(SessionTick.session_id == session_id, SessionTick.seq >= start)
        .order_by(SessionTick.seq)
        .limit(limit)
    )
    return list(db.scalars(q).all())


# ---------------------------------------------------------------- ingestion
def incomplete(db: DbSession) -> list[tuple[int, str, str]]:
    """Sessions whose log is still to be stored: running ones, and interrupted ones whose core has not been
    heard from since (``interrupt``)."""
    pending = Session.outcome.is_(None) | ((Session.outcome == INTERRUPTED) & Session.record_complete.is_(None))
    rows = db.execute(select(Session.id, Session.robot, Session.session_key).where(pending))
    return list(rows.tuples())


INTERRUPTED = "interrupted"


def interrupt(db: DbSession, robot: str, reason: str) -> list[int]:
    """The robot's core is gone: each of its sessions without an outcome becomes ``interrupted`` with the
    reason, its record still pending (``record_complete`` null) until the core is heard from again; the
    ingestion then stores the rest of the core's log and takes the log's word for the outcome."""
    rows = list(db.scalars(select(Session).where(Session.robot == robot, Session.outcome.is_(None))))
    for s in rows:
        s.state = s.outcome = INTERRUPTED
        s.record_note = reason
        s.ended_at = utcnow()
    db.commit()
    return [s.id for s in rows]


def store_page(db: DbSession, session_id: int, page: dict, final: dict | None = None) -> bool:
    """Store the page's lines with seq >= ticks_stored, in one transaction with the new ticks_stored;
    mark the session ended when the page completes the log, with the outcome ``final["state"]`` (the
    core's status while still on this session) or else the last line's state. Returns whether more
    pages follow."""
    try:
        s = db.get(Session, session_id, with_for_update=db.get_bind().dialect.name == "postgresql")
        assert s is not None
        stored = s.ticks_stored
        last_state: str | None = None
        text = page.get("rows") or ""
        for line in text.split("\n") if text else []:
            seq, state = wire.log_head(line)
            if seq < stored:
                continue
            if seq != stored:  # a gap: stop here, the next fetch starts again at ticks_stored
                break
            db.add(SessionTick(session_id=s.id, seq=seq, line=line))
            stored += 1
            last_state = state
        s.ticks_stored = stored
        # a command's record (an e-stop's "stopped") is newer than the lines still on their way: an ended
        # session's state does not go back to a moving one
        if last_state is not None and s.outcome is None and not (s.state in ENDED and last_state not in ENDED):
            s.state = last_state
        more = page.get("next") is not None
        if page.get("complete") and stored >= int(page.get("start", 0)) + (len(text.split("\n")) if text else 0):
            if last_state is None:
                last = db.scalar(
                    select(SessionTick.line).where(SessionTick.session_id == s.id).order_by(SessionTick.seq.desc())
                )
                last_state = wire.log_head(last)[1] if last else page.get("state")
            if final is not None:
                last_state = final.get("state") or last_state
                s.fault = final.get("fault")
            if s.outcome == INTERRUPTED:  # the core came back: its closed log says how the session ended
                s.record_note = None
            s.state = s.outcome = last_state or s.state  # no line and no state in the page: the one recorded
            s.ended_at = utcnow()
            s.record_complete = True
            more = False
        db.commit()
    except Exception:
        db.rollback()
        raise
    return more


def ingest_once(sessionmaker: Any, link: CoreLink, lost_since: dict[int, float] | None = None) -> None:
    """One pass over every incomplete session (a core that does not answer is tried again next pass).

    ``lost_since`` (kept by the caller between passes) holds since when a session's log has been seen
    cut short: the core is no longer on it, or has ended it, and its log has no end line (a restart, a
    full disk). After LOST_GRACE_S the session is closed as incomplete, with the reason."""
    lost_since = {} if lost_since is None else lost_since
    with sessionmaker() as db:
        todo = incomplete(db)
    for session_id, robot, key in todo:
        try:
            _ingest_session(sessionmaker, link, session_id, robot, key, lost_since)
        except CoreUnreachable:  # that core is gone (an interrupted session waits for it): the others go on
            continue


def _ingest_session(
    sessionmaker: Any, link: CoreLink, session_id: int, robot: str, key: str, lost_since: dict[int, float]
) -> None:
    for _ in range(1000):  # pages of 10,000 rows
        with sessionmaker() as db:
            stored = get_session(db, session_id).ticks_stored
            page = link.fetch_log_page(robot, key, stored)
            if page.get("ok"):
                final = None
                if page.get("complete"):  # the log is closed: the core's state is the session's outcome
                    st = link.command(robot, "status", timeout=1.0)
                    final = st if st.get("session") == key else None
                if store_page(db, session_id, page, final):
                    continue
                if page.get("complete"):
                    lost_since.pop(session_id, None)
                    return
            _check_lost(db, link, session_id, robot, key, page, lost_since)
        return


ENDED = ("finished", "stopped", "faulted")
LOST_GRACE_S = 3.0  # a normal end writes the log's end line within a tick; this is far beyond it


def _check_lost(
    db: DbSession, link: CoreLink, session_id: int, robot: str, key: str, page: dict, lost_since: dict[int, float]
) -> None:
    st = link.command(robot, "status", timeout=1.0)
    on_it = st.get("session") == key
    if on_it and st.get("state") not in ENDED:
        lost_since.pop(session_id, None)  # still running: its log grows
        s = get_session(db, session_id)
        if s.outcome == INTERRUPTED:  # only its link was lost, and the core went on: live again
            s.outcome, s.state, s.record_note, s.ended_at = None, st["state"], None, None
            db.commit()
        return
    first = lost_since.setdefault(session_id, time.monotonic())
    if time.monotonic() - first < LOST_GRACE_S:
        return
    lost_since.pop(session_id, None)
    s = get_session(db, session_id)
    where = (
        f"the core's log ends at tick {s.ticks_stored} without its end line"
        if page.get("ok")
        else f"the core has no log of it ({page.get('reason')})"
    )
    if on_it:
        s.outcome = s.state = st["state"]
        s.fault = st.get("fault") or s.fault
        s.record_note = f"record incomplete: {where}" + (f": {s.fault}" if s.fault else "")
    else:
        s.outcome = s.state = INTERRUPTED
        s.record_note = (
            f"record incomplete: the core of robot {robot!r} is no longer on this session (it restarted or "
            f"moved on); {where}"
        )
    s.record_complete = False
    s.ended_at = utcnow()
    db.commit()
