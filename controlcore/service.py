"""The control-core process: one robot's control loop (controlcore.loop on the real-time clock) behind the
Zenoh API of controlcore.wire, and its session log.

Threads and who owns what:

* the control thread runs ``Loop.run`` on absolute deadlines (or the simulated clock, for a twin): it
  reads the drivers, applies queued commands at tick boundaries, runs the watchdogs and the controller,
  commands the actuators, and hands its typed records to a bounded queue (never blocking: a full queue
  drops telemetry and counts it, never control);
* the telemetry thread turns the records into state messages and events, appends each tick to the
  session log *before* publishing it, and publishes state and events (state with congestion control
  DROP: a put never blocks);
* Zenoh's own threads run the queryables: they validate, build a controller for ``load`` (fitting the
  DMP off the control thread) and wait (at most REPLY_TIMEOUT_S) for the control thread's verdict.

E-stop: the queryable sets a flag and wakes the loop's wait, so the brake is applied on the control
thread within microseconds of the query, not at the next deadline.  The run states are the loop's
(controlcore.loop.RunState).  The core never depends on the backend: a session runs to its end or
stops safely on its own.
"""

from __future__ import annotations

import collections
import gc
import json
import math
import os
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from controlcore import wire, zenoh_access
from controlcore.approach import Approacher, ApproachLimits
from controlcore.controller import Controller, ControllerConfig
from controlcore.interfaces import Robot
from controlcore.kinematics import PoseIndices, evaluate_pose
from controlcore.loop import (
    Clock,
    EvaderChange,
    Loop,
    RealTimeClock,
    Record,
    Reply,
    RunState,
    SessionClosed,
    SessionOpened,
    TickRecord,
    Transition,
)
from controlcore.motion_limits import check_motion
from controlcore.profiles import FORCE_COLUMNS, POSE_COLUMNS, TableError, parse_table, validate_profile
from controlcore.safety import SafetyLimits
from controlcore.sessionlog import LogReader, SessionLog, check_session_id, log_path

__all__ = ["CoreService", "ServiceConfig", "State", "zenoh_config"]

State = RunState  # the core's states are the loop's

REPLY_TIMEOUT_S = 0.5
LOG_PAGE_ROWS = 10_000
LOG_READERS = 16  # sessions whose log readers (their row index) the core keeps, the latest queried
REALTIME_PRIORITY = 50  # SCHED_FIFO priority of the control thread, where the OS allows it
GIL_SWITCH_S = 0.001  # a thread waiting for the GIL gets it within about this long


@dataclass(frozen=True)
class ServiceConfig:
    robot: str = "genu1"
    dt_s: float = 0.01
    log_dir: Path = Path("genu-logs")
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    approach: ApproachLimits = field(default_factory=ApproachLimits)  # every start's path to the first pose
    telemetry_queue: int = 6000  # records: a minute of ticks between the loop and the disk

    def __post_init__(self) -> None:
        wire.keys(self.robot)
        if not (0.001 <= self.dt_s <= 0.1):
            raise ValueError("dt_s must be between 1 ms and 100 ms")


def zenoh_config(
    mode: str = "peer",
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    file: Path | None = None,
    *,
    users: Path | None = None,
    robot: str | None = None,
    credentials: Path | None = None,
) -> zenoh.Config:
    """A Zenoh config: from a JSON5 file, or peer on loopback (multicast scouting off) by default.

    ``users`` (a dictionary file) with ``robot``: the session refuses links without one of its user:password
    pairs and applies the clinic's access rules for that robot (controlcore.zenoh_access).  ``credentials``
    (a ``user:password`` file): the session opens its links as that user; a peer that connects with
    credentials listens nowhere itself, so nothing reaches it but through the link it authenticated."""
    if file is not None:
        return zenoh.Config.from_file(str(file))
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if listen is None and credentials is not None and mode == "peer":
        listen = []
    if listen is not None:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    if connect is not None:
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    if users is not None:
        zenoh_access.protect(cfg, users, robot or "*", router=mode == "router")
    if credentials is not None:
        zenoh_access.authenticate(cfg, credentials)
    return cfg


class CoreService:
    """One robot's control core.  ``advance`` moves a simulated world on by dt (None for hardware);
    ``clock`` is the drivers' time base [s] (the simulator's, or time.monotonic); ``loop_clock`` paces the
    loop (real time by default; a SimClock for a twin that runs as fast as it can)."""

    def __init__(
        self,
        robot: Robot,
        config: ServiceConfig,
        zconfig: zenoh.Config,
        advance: Callable[[float], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        loop_clock: Clock | None = None,
    ) -> None:
        self.robot = robot
        self.cfg = config
        self._zconfig = zconfig
        self.keys = wire.keys(config.robot)
        self._telemetry: queue.Queue = queue.Queue(maxsize=config.telemetry_queue)
        self._dropped = 0
        self.loop = Loop(
            robot,
            config.dt_s,
            loop_clock or RealTimeClock(config.dt_s),
            now=clock,
            advance=advance,
            limits=config.safety,
            listener=self._emit,
            approach=Approacher(config.approach),
        )
        self._closing = threading.Event()
        self._threads: list[threading.Thread] = []
        self._session_z: zenoh.Session | None = None
        self._readers: collections.OrderedDict[str, LogReader] = collections.OrderedDict()
        self._readers_lock = threading.Lock()

    @property
    def state(self) -> RunState:
        return self.loop.state

    @property
    def fault(self) -> str | None:
        return self.loop.fault

    @property
    def session(self) -> str | None:
        return self.loop.session

    @property
    def stats(self) -> dict[str, Any]:
        """The loop's figures (ticks, overruns, missed, period_ms, jitter_ms, jitter_max_ms) and the
        telemetry records dropped on a full queue."""
        return {**self.loop.stats, "dropped_telemetry": self._dropped}

    @property
    def estop_latencies_s(self) -> list[float]:
        return self.loop.estop_latencies_s

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        z = self._session_z = zenoh.open(self._zconfig)
        self._pub_state = z.declare_publisher(
            self.keys["state"],
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
            express=True,
        )
        self._pub_events = z.declare_publisher(
            self.keys["events"],
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self._queryables = [
            z.declare_queryable(f"{self.keys['cmd']}/{verb}", self._make_handler(verb)) for verb in wire.COMMANDS
        ]
        self._queryables.append(z.declare_queryable(f"{self.keys['log']}/*", self._on_log_query))
        self._token = z.liveliness().declare_token(self.keys["alive"])
        self.robot.brake()
        for target, name in ((self._telemetry_loop, "genu-telemetry"), (self._control_thread, "genu-control")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        """Brake, stop the threads, close the session log and the Zenoh session."""
        self._closing.set()
        self.loop.wake()
        for t in reversed(self._threads):
            t.join(timeout=2.0)
        if self._session_z is not None:
            self._token.undeclare()
            self._session_z.close()
            self._session_z = None

    def __enter__(self) -> CoreService:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- control thread
    def _realtime_setup(self) -> None:
        """Best effort, on the control thread: FIFO priority if the OS grants it, shorter GIL hand-offs,
        and the start-up heap frozen out of the garbage collector so a full collection stays short."""
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))
            self.loop.stats["realtime_priority"] = True
        except (AttributeError, OSError):
            self.loop.stats["realtime_priority"] = False
        sys.setswitchinterval(GIL_SWITCH_S)
        gc.collect()
        gc.freeze()

    def _control_thread(self) -> None:
        self._realtime_setup()
        try:
            self.loop.run(self._closing)
        finally:
            self._telemetry.put(None)  # blocking: the telemetry thread must see its end

    def _emit(self, record: Record) -> None:
        try:
            self._telemetry.put_nowait(record)
        except queue.Full:
            self._dropped += 1

    # ---------------------------------------------------------------- telemetry thread
    def _telemetry_loop(self) -> None:
        log: SessionLog | None = None
        session_seq = 0
        while True:
            rec = self._telemetry.get()
            if rec is None:
                break
            if isinstance(rec, TickRecord):
                msg = self._state_message(rec)
                if log is not None and msg.session is not None:
                    try:
                        log.append(wire.log_line(msg, session_seq))
                        log.flush_due(msg.t_s)
                    except OSError as exc:
                        text = f"the session log failed at tick {session_seq}: {exc.strerror}"
                        self._log_failed(log, msg.session, msg.t_s, text)
                        log = None
                    session_seq += 1
                msg.sent_ns = time.monotonic_ns()
                self._pub_state.put(msg.to_json())
            elif isinstance(rec, Transition):
                extra: dict[str, Any] = {"from": rec.frm.value, "to": rec.to.value}
                if rec.cause is not None:
                    extra["cause"] = rec.cause
                kind = "fault" if rec.to == RunState.FAULTED else "state"
                self._put_event(wire.event(kind, rec.t_s, self.cfg.robot, rec.session, rec.text, **extra))
            elif isinstance(rec, EvaderChange):
                kind = "evader_enter" if rec.engaged else "evader_exit"
                text = (
                    f"{kind.replace('_', ' ')}: limbs {rec.pair[0] + 1} and {rec.pair[1] + 1}, "
                    f"Omega_min {rec.omega_min_deg:.2f} deg"
                )
                self._put_event(wire.event(kind, rec.t_s, self.cfg.robot, rec.session, text))
            elif isinstance(rec, SessionOpened):
                try:
                    log = SessionLog(self.cfg.log_dir, rec.session, self.cfg.robot, self.cfg.dt_s, rec.t_s)
                except OSError as exc:
                    self._log_failed(None, rec.session, rec.t_s, f"cannot open the session log: {exc.strerror}")
                    log = None
                session_seq = 0
            elif isinstance(rec, SessionClosed) and log is not None:
                try:
                    log.close(rec.state.value)
                except OSError as exc:
                    self._log_failed(log, log.session, 0.0, f"cannot close the session log: {exc.strerror}")
                log = None
        if log is not None:
            try:
                log.close(self.state.value)
            except OSError as exc:
                self._log_failed(log, log.session, 0.0, f"cannot close the session log: {exc.strerror}")

    def _log_failed(self, log: SessionLog | None, session: str, now: float, text: str) -> None:
        """Telemetry thread: give up on the log (the disk is full or gone), say so, and have the loop stop
        the exercise safely: a session that cannot be recorded must not go on."""
        if log is not None:
            log.abandon()
        self.loop.request_safe_stop(text)
        self._put_event(wire.event("log_gap", now, self.cfg.robot, session, text))

    def _put_event(self, ev: dict) -> None:
        if self._session_z is not None:
            self._pub_events.put(wire.encode(ev))

    def _state_message(self, rec: TickRecord) -> wire.StateMessage:
        out, y = rec.out, rec.y
        ind: PoseIndices | None
        if out is not None:
            ind = out.indices
            q_ref, f_eva, f_adm, tau = out.q_ref, out.f_eva, out.f_adm, out.tau
            progress, phase, ev, pin = out.progress, out.phase, out.evader_active, out.sing_pin
        else:
            ind = evaluate_pose(y) if np.all(np.isfinite(y)) else None
            q_ref, f_eva, f_adm, tau = None, np.zeros(4), np.zeros(4), np.zeros(4)
            progress, phase, ev, pin = 0.0, 1.0, False, False
        return wire.state_message(
            t_s=rec.t_s,
            seq=rec.seq,
            robot=self.cfg.robot,
            session=rec.session,
            state=rec.state.value,
            progress=progress,
            phase=phase,
            y_ref=rec.y_ref,
            y=y,
            q_ref=q_ref,
            q=rec.q,
            omega_deg=ind.omega_deg if ind is not None else [math.nan] * 6,
            omega_min_deg=ind.omega_min_deg if ind is not None else math.nan,
            pair=ind.pair if ind is not None else (0, 0),
            det_jd=ind.det_jd if ind is not None else math.nan,
            evader_active=ev,
            sing_pin=pin,
            wrench=rec.wrench,
            f_eva=f_eva,
            f_adm=f_adm,
            tau=tau,
            period_ms=rec.period_ms,
            jitter_ms=rec.jitter_ms,
            overruns=rec.overruns,
            fault=rec.fault,
        )

    # ---------------------------------------------------------------- Zenoh threads
    def _make_handler(self, verb: str) -> Callable[[zenoh.Query], None]:
        def handler(query: zenoh.Query) -> None:
            t_received = time.monotonic()
            try:
                if verb == "estop":
                    result = self._estop(t_received)
                elif verb == "load":
                    result = self._load(query)
                elif verb == "start":
                    result = self._submit("start", self._refuse_start)
                else:
                    result = self._submit(verb)
            except Exception as exc:  # a reply must go out whatever went wrong
                result = wire.reply(False, self.state.value, f"internal error: {exc}")
            query.reply(query.key_expr, wire.encode(result), encoding=zenoh.Encoding.APPLICATION_JSON)

        return handler

    def _submit(self, verb: str, arg: Any = None) -> dict:
        reply = self.loop.request(verb, arg, REPLY_TIMEOUT_S)
        if reply is None:
            return wire.reply(False, self.state.value, "the control loop did not answer in time")
        if "loop" in reply.extra:  # status: the loop's figures and the telemetry's
            reply.extra["loop"]["dropped_telemetry"] = self._dropped
        return _wire_reply(reply)

    def _refuse_start(self, session: str) -> str | None:
        """At the tick boundary of a start: a session id is never reused (its log would be overwritten)."""
        if self.cfg.log_dir is not None and log_path(self.cfg.log_dir, session).exists():
            return f"session {session} already has a log: load it under a new session id"
        return None

    def _estop(self, t_received: float) -> dict:
        if not self.loop.estop(t_received, REPLY_TIMEOUT_S):
            self.robot.brake()  # the loop is stuck: brake from here rather than not at all
            return wire.reply(False, self.state.value, "control loop unresponsive: braked from the API thread")
        return wire.reply(True, self.state.value, estop=True)

    def _load(self, query: zenoh.Query) -> dict:
        st = self.state.value
        if query.payload is None:
            return wire.reply(False, st, "load needs a JSON payload: session, profile and optionally force, params")
        try:
            req = wire.decode(query.payload.to_bytes())
            session = check_session_id(req.get("session"))
            profile = _table(req.get("profile"), POSE_COLUMNS, "profile")
            force = None if req.get("force") is None else _table(req["force"], FORCE_COLUMNS, "force")
            dt = float(req.get("dt_s", self.cfg.dt_s))
            if abs(dt - self.cfg.dt_s) > 1e-9:
                raise ValueError(f"dt_s {dt:g} s does not match the core's period {self.cfg.dt_s:g} s")
            if force is not None and len(force) != len(profile):
                raise ValueError(f"force has {len(force)} rows where the profile has {len(profile)}")
            validate_profile(profile, within_limits=True)
            check_motion(profile, self.cfg.dt_s)
            params = req.get("params") or {}
            if not isinstance(params, dict):
                raise ValueError("params must be an object of controller settings")
            config = ControllerConfig.build(dt_s=self.cfg.dt_s, **params)
            controller = Controller(profile, force, config)
        except (ValueError, TypeError, TableError, wire.WireError) as exc:
            return wire.reply(False, st, f"refused: {exc}")
        return self._submit("load", (controller, session))

    def _on_log_query(self, query: zenoh.Query) -> None:
        session = str(query.key_expr).rsplit("/", 1)[-1]
        result = self.log_page(session, query.parameters.get("from"))
        query.reply(query.key_expr, wire.encode(result), encoding=zenoh.Encoding.APPLICATION_JSON)

    def log_page(self, session: str, start_text: str | None) -> dict:
        """The reply to ``log/<session>?from=<row>``: up to LOG_PAGE_ROWS rows from there, ``next`` the row
        after them while more are written, ``complete`` once the end line is and every row was served.  Its
        cost is the page and what was appended since the last query, not the log's length (LogReader)."""
        try:
            start = int(start_text or 0)
            path = log_path(self.cfg.log_dir, session)
            with self._readers_lock:
                reader = self._readers.pop(session, None) or LogReader(path)
                self._readers[session] = reader  # the latest queried last
                while len(self._readers) > LOG_READERS:
                    self._readers.popitem(last=False)
            page = reader.page(start, LOG_PAGE_ROWS)
        except FileNotFoundError:
            return wire.reply(False, self.state.value, f"no log for session {session}")
        except ValueError as exc:
            return wire.reply(False, self.state.value, str(exc))
        nxt = start + len(page.lines)
        return wire.reply(
            True,
            self.state.value,
            session=session,
            columns=page.columns,
            start=start,
            rows="\n".join(page.lines),
            next=nxt if nxt < page.rows else None,
            complete=page.complete and nxt >= page.rows,
            meta=page.meta,
        )


def _wire_reply(r: Reply) -> dict:
    return wire.reply(r.ok, r.state.value, r.reason, **r.extra)


def _table(value: Any, columns: tuple[str, ...], name: str) -> np.ndarray:
    """A table given inline in a load request: a list of rows, or the text of a table file."""
    if isinstance(value, str):
        return parse_table(value, columns, name)
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != len(columns) or len(arr) < 3:
        raise ValueError(f"{name} must be a table of at least 3 rows of {len(columns)} numbers ({', '.join(columns)})")
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        r, c = bad[0]
        raise ValueError(f"{name} row {r + 1} column {columns[c]} is not finite")
    return arr
