"""The control-core process: one robot, a 100 Hz loop, and the Zenoh API of controlcore.wire.

Threads and who owns what:

* the control thread runs the loop on absolute deadlines (time.monotonic_ns), reads the drivers,
  applies queued commands at tick boundaries, runs the watchdogs and the controller, commands the
  actuators, and hands one telemetry record per tick to a bounded queue (never blocking: a full queue
  drops telemetry and counts it, never control);
* the telemetry thread turns records into state messages, appends them to the session log *before*
  publishing them, and publishes state and events (Zenoh congestion control DROP: a put never blocks);
* Zenoh's own threads run the queryables: they validate, build a controller for ``load`` (fitting the
  DMP off the control thread) and wait (at most REPLY_TIMEOUT_S) for the control thread's verdict.

E-stop: the queryable sets a flag and wakes the loop's wait, so the brake is applied on the control
thread within microseconds of the query, not at the next deadline.

States: idle -> loaded -> running <-> paused -> stopping -> stopped, running -> finished, any -> faulted
on a watchdog, any -> stopped on e-stop; load is accepted again from idle, loaded, finished, stopped and
faulted.  The core never depends on the backend: a session runs to its end or stops safely on its own.
"""

from __future__ import annotations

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
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from controlcore import wire
from controlcore.controller import Controller, ControllerConfig, Measurement, TickOutput
from controlcore.interfaces import Robot
from controlcore.kinematics import evaluate_pose
from controlcore.motion_limits import check_motion
from controlcore.profiles import FORCE_COLUMNS, POSE_COLUMNS, TableError, parse_table
from controlcore.safety import SafetyLimits, Watchdog
from controlcore.sessionlog import SessionLog, check_session_id, log_path, read_log
from controlcore.tracking import validate_profile

__all__ = ["CoreService", "ServiceConfig", "State", "zenoh_config"]

REPLY_TIMEOUT_S = 0.5
STOP_RAMP_S = 1.0  # the phase slows from full speed to a halt over this time on "stop"
STOP_REST_M_S = 1e-4  # then the reference is at rest when its speed is below this [m/s]
STOP_SETTLE_S = 2.0  # ... or the brakes close this long after the ramp whatever the reference does
LOG_PAGE_ROWS = 10_000
REALTIME_PRIORITY = 50  # SCHED_FIFO priority of the control thread, where the OS allows it
GIL_SWITCH_S = 0.001  # a thread waiting for the GIL gets it within about this long


class State(StrEnum):
    IDLE = "idle"
    LOADED = "loaded"
    RUNNING = "running"
    PAUSED = "paused"
    STOPPING = "stopping"
    FINISHED = "finished"
    STOPPED = "stopped"
    FAULTED = "faulted"


LOADABLE = {State.IDLE, State.LOADED, State.FINISHED, State.STOPPED, State.FAULTED}
MOVING = {State.RUNNING, State.PAUSED, State.STOPPING}


@dataclass(frozen=True)
class ServiceConfig:
    robot: str = "genu1"
    dt_s: float = 0.01
    log_dir: Path = Path("genu-logs")
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    telemetry_queue: int = 6000  # records: a minute of ticks between the loop and the disk

    def __post_init__(self) -> None:
        wire.keys(self.robot)
        if not (0.001 <= self.dt_s <= 0.1):
            raise ValueError("dt_s must be between 1 ms and 100 ms")


def zenoh_config(
    mode: str = "peer", listen: list[str] | None = None, connect: list[str] | None = None, file: Path | None = None
) -> zenoh.Config:
    """A Zenoh config: from a JSON5 file, or peer on loopback (multicast scouting off) by default."""
    if file is not None:
        return zenoh.Config.from_file(str(file))
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if listen is not None:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    if connect is not None:
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


@dataclass
class _Command:
    verb: str
    arg: Any = None
    done: threading.Event = field(default_factory=threading.Event)
    result: dict | None = None


class CoreService:
    """One robot's control core.  ``advance`` moves a simulated world on by dt (None for hardware);
    ``clock`` is the drivers' time base [s] (the simulator's, or time.monotonic)."""

    def __init__(
        self,
        robot: Robot,
        config: ServiceConfig,
        zconfig: zenoh.Config,
        advance: Callable[[float], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.robot = robot
        self.cfg = config
        self._zconfig = zconfig
        self._advance = advance
        self._clock = clock
        self.keys = wire.keys(config.robot)
        self.state = State.IDLE
        self.session: str | None = None
        self.fault: str | None = None
        self._controller: Controller | None = None
        self._y_ref: np.ndarray | None = None
        self._commands: queue.SimpleQueue[_Command] = queue.SimpleQueue()
        self._telemetry: queue.Queue = queue.Queue(maxsize=config.telemetry_queue)
        self._wake = threading.Event()
        self._estop_at: float | None = None
        self._estop_ack = threading.Event()
        self._closing = threading.Event()
        self._watchdog = Watchdog(config.safety, ControllerConfig().pdg.tau_max_n)
        self._stop_rate = 1.0
        self._stop_elapsed = 0.0
        self._seq = 0
        self._evader_was = False
        self._last_tau: np.ndarray | None = None
        self._last_omega = math.inf
        self._close_pending: str | None = None
        self._in_tick = False
        # set by the telemetry thread when the session log cannot be written; the control thread then
        # stops the exercise along the DMP, because a session that cannot be recorded must not go on
        self._log_failure: str | None = None
        self.stats = {
            "ticks": 0,
            "overruns": 0,
            "missed": 0,
            "dropped_telemetry": 0,
            "period_ms": 0.0,
            "jitter_ms": 0.0,
            "jitter_max_ms": 0.0,
        }
        self.estop_latencies_s: list[float] = []
        self._threads: list[threading.Thread] = []
        self._session_z: zenoh.Session | None = None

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
        for target, name in ((self._telemetry_loop, "genu-telemetry"), (self._control_loop, "genu-control")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        """Brake, stop the threads, close the session log and the Zenoh session."""
        self._closing.set()
        self._wake.set()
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
            self.stats["realtime_priority"] = True
        except (AttributeError, OSError):
            self.stats["realtime_priority"] = False
        sys.setswitchinterval(GIL_SWITCH_S)
        gc.collect()
        gc.freeze()

    def _control_loop(self) -> None:
        self._realtime_setup()
        period = round(self.cfg.dt_s * 1e9)
        deadline = time.monotonic_ns() + period
        last_start = None
        try:
            while not self._closing.is_set():
                while True:
                    remaining = deadline - time.monotonic_ns()
                    if remaining <= 0:
                        break
                    if self._wake.wait(remaining / 1e9):
                        self._wake.clear()
                        if self._estop_at is not None:
                            self._apply_estop()
                        if self._closing.is_set():
                            return
                start = time.monotonic_ns()
                if self._estop_at is not None:
                    self._apply_estop()
                late = start - deadline
                if last_start is not None:
                    self.stats["period_ms"] = (start - last_start) / 1e6
                last_start = start
                self.stats["jitter_ms"] = late / 1e6
                self.stats["jitter_max_ms"] = max(self.stats["jitter_max_ms"], late / 1e6)
                if late >= period:
                    self.stats["missed"] += late // period
                try:
                    self._tick()
                except Exception as exc:  # the loop must outlive any one tick: brake and fault instead
                    self.robot.brake()
                    self.fault = f"internal error in the control tick: {type(exc).__name__}: {exc}"
                    if self.state in MOVING:
                        self._transition(State.FAULTED, self.fault, cause=self.fault)
                self.stats["ticks"] += 1
                deadline += period
                if time.monotonic_ns() > deadline:
                    self.stats["overruns"] += 1
        finally:
            self.robot.brake()
            self._emit(("close", self.state.value))
            self._emit(None)

    def _apply_estop(self) -> None:
        self.robot.brake()
        t = self._estop_at
        self._estop_at = None
        if t is not None:
            self.estop_latencies_s.append(time.monotonic() - t)
        if self.state != State.STOPPED or self.session is not None:
            self._transition(State.STOPPED, "e-stop")
        self._estop_ack.set()

    def _tick(self) -> None:
        self._in_tick = True
        try:
            self._tick_body()
        finally:
            self._in_tick = False
        if self._close_pending is not None:
            self._emit(("close", self._close_pending))
            self._close_pending = None

    def _tick_body(self) -> None:
        now = self._clock()
        robot = self.robot
        q = robot.read_positions()
        pose = robot.read_pose()
        wrench = robot.read_wrench()
        while True:
            try:
                cmd = self._commands.get_nowait()
            except queue.Empty:
                break
            cmd.result = self._apply(cmd, q, pose.y, now)
            cmd.done.set()
        if self._log_failure is not None and self.state in (State.RUNNING, State.PAUSED):
            self.fault = self._log_failure
            self._stop_rate = 1.0
            self._stop_elapsed = 0.0
            self._transition(State.STOPPING, f"stopping safely: {self._log_failure}", cause=self._log_failure)
        out: TickOutput | None = None
        if self.state in MOVING and self._controller is not None:
            ctrl = self._controller
            fault = self._watchdog.check(now, q, pose, wrench, self._last_tau, self._last_omega)
            if fault is None:
                fault = robot.fault()
            if fault is not None:
                robot.brake()
                self.fault = fault
                self._transition(State.FAULTED, fault, cause=fault)
            else:
                m = Measurement(q, pose.y, wrench.wrench)
                if self.state == State.PAUSED:
                    out = ctrl.hold(m)
                elif self.state == State.STOPPING:
                    self._stop_rate = max(0.0, self._stop_rate - self.cfg.dt_s / STOP_RAMP_S)
                    out = ctrl.tick(m, self._stop_rate)
                    self._stop_elapsed += self.cfg.dt_s
                    if self._stop_rate == 0.0 and np.abs(out.qd_ref).max() < STOP_REST_M_S:
                        robot.brake()
                        self._transition(State.STOPPED, "stopped at rest along the exercise")
                    elif self._stop_elapsed >= STOP_RAMP_S + STOP_SETTLE_S:
                        # a patient still pushing keeps the admittance moving the reference: brake anyway
                        robot.brake()
                        self._transition(State.STOPPED, "stopped: braked while the reference still moved")
                else:
                    out = ctrl.tick(m)
                if out is not None and self.state in MOVING:
                    self._last_tau = robot.command_force(out.tau)
                    self._last_omega = out.indices.omega_min_deg
                    # engaged while below a threshold or while its integrators still push (eq. 25): the
                    # bare threshold flag flickers as the evader holds Omega_min at its limit
                    engaged = out.evader_active or bool(np.any(out.f_eva))
                    if engaged != self._evader_was:
                        self._evader_was = engaged
                        kind = "evader_enter" if engaged else "evader_exit"
                        self._event(
                            kind,
                            f"{kind.replace('_', ' ')}: limbs {out.indices.pair[0] + 1} and "
                            f"{out.indices.pair[1] + 1}, Omega_min {out.indices.omega_min_deg:.2f} deg",
                        )
                    if self.state == State.RUNNING and ctrl.finished:
                        robot.brake()
                        self._transition(State.FINISHED, "exercise completed")
        if self._advance is not None:
            self._advance(self.cfg.dt_s)
        self._seq += 1
        rec = (
            self._seq,
            now,
            self.session,
            self.state.value,
            out,
            q,
            pose.y,
            wrench.wrench,
            self._y_ref_now(out),
            self.stats["period_ms"],
            self.stats["jitter_ms"],
            self.stats["overruns"],
            self.fault,
        )
        self._emit(("tick", rec))

    def _y_ref_now(self, out: TickOutput | None) -> np.ndarray | None:
        if out is None or self._y_ref is None:
            return None
        return self._y_ref[min(self._controller.dmp.n, len(self._y_ref) - 1)]  # type: ignore[union-attr]

    def _emit(self, item: Any) -> None:
        try:
            self._telemetry.put_nowait(item)
        except queue.Full:
            self.stats["dropped_telemetry"] += 1

    def _event(self, kind: str, text: str, **extra: Any) -> None:
        self._emit(("event", wire.event(kind, self._clock(), self.cfg.robot, self.session, text, **extra)))

    def _transition(self, to: State, text: str, **extra: Any) -> None:
        frm = self.state
        self.state = to
        self._event("fault" if to == State.FAULTED else "state", text, **{"from": frm.value, "to": to.value}, **extra)
        if to in (State.FINISHED, State.STOPPED, State.FAULTED) and frm in MOVING:
            if self._in_tick:
                self._close_pending = to.value  # after this tick's record, so the log keeps it
            else:
                self._emit(("close", to.value))

    def _apply(self, cmd: _Command, q: np.ndarray, y: np.ndarray, now: float) -> dict:
        """A command at a tick boundary (control thread): the state machine's only door."""
        st = self.state
        refuse = lambda why: wire.reply(False, st.value, why)  # noqa: E731
        if cmd.verb == "status":
            return wire.reply(
                True,
                st.value,
                session=self.session,
                fault=self.fault,
                progress=None
                if self._controller is None
                else min(1.0, self._controller.dmp.n / (self._controller.rows - 1)),
                loop={k: v for k, v in self.stats.items()},
            )
        if cmd.verb == "load":
            if st not in LOADABLE:
                return refuse(f"cannot load while {st.value}: stop the exercise first")
            controller, session, y_ref = cmd.arg
            self._controller, self.session, self._y_ref = controller, session, y_ref
            self.fault = None
            self._transition(State.LOADED, f"loaded session {session}")
            return wire.reply(True, self.state.value, session=session, rows=controller.rows)
        if cmd.verb == "start":
            if st != State.LOADED:
                return refuse(f"cannot start while {st.value}: load an exercise first")
            assert self._controller is not None and self.session is not None
            if self.cfg.log_dir is not None and log_path(self.cfg.log_dir, self.session).exists():
                return refuse(f"session {self.session} already has a log: load it under a new session id")
            self._controller.start(q)
            self._watchdog.tau_max_n = self._controller.config.pdg.tau_max_n
            self._watchdog.reset(y, now)
            self._last_tau, self._last_omega = None, math.inf
            self._stop_rate = 1.0
            self._evader_was = False
            try:
                self.robot.enable()
            except Exception as exc:  # the drives refuse: say why, stay loaded
                self.robot.brake()
                return refuse(f"the actuators cannot be enabled: {exc}")
            self._log_failure = None
            self._emit(("open", (self.session, now)))
            self._transition(State.RUNNING, f"session {self.session} started")
            return wire.reply(True, self.state.value, session=self.session)
        if cmd.verb == "pause":
            if st != State.RUNNING:
                return refuse(f"cannot pause while {st.value}")
            self._transition(State.PAUSED, "paused")
            return wire.reply(True, self.state.value)
        if cmd.verb == "resume":
            if st != State.PAUSED:
                return refuse(f"cannot resume while {st.value}")
            self._transition(State.RUNNING, "resumed")
            return wire.reply(True, self.state.value)
        if cmd.verb == "stop":
            if st not in (State.RUNNING, State.PAUSED):
                return refuse(f"nothing to stop while {st.value}")
            self._stop_rate = 1.0
            self._stop_elapsed = 0.0
            self._transition(State.STOPPING, "stopping along the exercise")
            return wire.reply(True, self.state.value)
        return refuse(f"unknown command {cmd.verb!r}")

    # ---------------------------------------------------------------- telemetry thread
    def _telemetry_loop(self) -> None:
        log: SessionLog | None = None
        session_seq = 0
        while True:
            item = self._telemetry.get()
            if item is None:
                break
            kind, body = item
            if kind == "open":
                session, now = body
                try:
                    log = SessionLog(self.cfg.log_dir, session, self.cfg.robot, self.cfg.dt_s, now)
                except OSError as exc:
                    log = self._log_failed(None, session, now, f"cannot open the session log: {exc.strerror}")
                session_seq = 0
            elif kind == "close":
                if log is not None:
                    try:
                        log.close(body)
                    except OSError as exc:
                        self._log_failed(log, log.session, 0.0, f"cannot close the session log: {exc.strerror}")
                    log = None
            elif kind == "event":
                self._put_event(body)
            elif kind == "tick":
                msg = self._state_message(body)
                if log is not None and msg["session"] is not None:
                    try:
                        log.append(wire.log_line(msg, session_seq))
                        log.flush_due(msg["t_s"])
                    except OSError as exc:
                        text = f"the session log failed at tick {session_seq}: {exc.strerror}"
                        log = self._log_failed(log, msg["session"], msg["t_s"], text)
                    session_seq += 1
                msg["sent_ns"] = time.monotonic_ns()
                self._pub_state.put(wire.encode(msg))
        if log is not None:
            try:
                log.close(self.state.value)
            except OSError as exc:
                self._log_failed(log, log.session, 0.0, f"cannot close the session log: {exc.strerror}")

    def _log_failed(self, log: SessionLog | None, session: str, now: float, text: str) -> None:
        """Telemetry thread: give up on the log (the disk is full or gone), say so, and have the control
        thread stop the exercise safely. Returns None, the log from now on."""
        if log is not None:
            log.abandon()
        self._log_failure = text
        self._put_event(wire.event("log_gap", now, self.cfg.robot, session, text))

    def _put_event(self, ev: dict) -> None:
        if self._session_z is not None:
            self._pub_events.put(wire.encode(ev))

    def _state_message(self, rec: tuple) -> dict:
        seq, now, session, state, out, q, y, wrench, y_ref, period, jitter, overruns, fault = rec
        if out is not None:
            ind = out.indices
            q_ref, f_eva, f_adm, tau = out.q_ref, out.f_eva, out.f_adm, out.tau
            progress, phase, ev, pin = out.progress, out.phase, out.evader_active, out.sing_pin
        else:
            ind = evaluate_pose(y) if np.all(np.isfinite(y)) else None
            q_ref, f_eva, f_adm, tau = None, [0.0] * 4, [0.0] * 4, [0.0] * 4
            progress, phase, ev, pin = 0.0, 1.0, False, False
        return wire.state_message(
            t_s=now,
            seq=seq,
            robot=self.cfg.robot,
            session=session if out is not None else None,
            state=state,
            progress=progress,
            phase=phase,
            y_ref=y_ref,
            y=y,
            q_ref=q_ref,
            q=q,
            omega_deg=ind.omega_deg if ind is not None else [math.nan] * 6,
            omega_min_deg=ind.omega_min_deg if ind is not None else math.nan,
            pair=ind.pair if ind is not None else (0, 0),
            det_jd=ind.det_jd if ind is not None else math.nan,
            evader_active=ev,
            sing_pin=pin,
            wrench=wrench,
            f_eva=f_eva,
            f_adm=f_adm,
            tau=tau,
            period_ms=period,
            jitter_ms=jitter,
            overruns=overruns,
            fault=fault,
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
                else:
                    result = self._submit(_Command(verb))
            except Exception as exc:  # a reply must go out whatever went wrong
                result = wire.reply(False, self.state.value, f"internal error: {exc}")
            query.reply(query.key_expr, wire.encode(result), encoding=zenoh.Encoding.APPLICATION_JSON)

        return handler

    def _submit(self, cmd: _Command) -> dict:
        self._commands.put(cmd)
        if not cmd.done.wait(REPLY_TIMEOUT_S):
            return wire.reply(False, self.state.value, "the control loop did not answer in time")
        assert cmd.result is not None
        return cmd.result

    def _estop(self, t_received: float) -> dict:
        self._estop_ack.clear()
        self._estop_at = t_received
        self._wake.set()
        if not self._estop_ack.wait(REPLY_TIMEOUT_S):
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
        return self._submit(_Command("load", (controller, session, profile)))

    def _on_log_query(self, query: zenoh.Query) -> None:
        session = str(query.key_expr).rsplit("/", 1)[-1]
        try:
            start = int(query.parameters.get("from") or 0)
            path = log_path(self.cfg.log_dir, session)
            content = read_log(path)
        except FileNotFoundError:
            result = wire.reply(False, self.state.value, f"no log for session {session}")
        except ValueError as exc:
            result = wire.reply(False, self.state.value, str(exc))
        else:
            rows = content.rows[start : start + LOG_PAGE_ROWS]
            nxt = start + len(rows)
            result = wire.reply(
                True,
                self.state.value,
                session=session,
                columns=content.columns,
                start=start,
                rows="\n".join(",".join(r) for r in rows),
                next=nxt if nxt < len(content.rows) else None,
                complete=content.complete and nxt >= len(content.rows),
                meta=content.meta,
            )
        query.reply(query.key_expr, wire.encode(result), encoding=zenoh.Encoding.APPLICATION_JSON)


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
