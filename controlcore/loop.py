"""The control loop: read the sensors, run the watchdogs, step the controller, command the actuators, record.

One ``Loop`` drives one robot, whatever runs it: ``genu core`` on the real-time clock (absolute deadlines
on CLOCK_MONOTONIC, the Zenoh adapter in controlcore.service around it), and ``genu experiment``,
``genu simulate``, ``genu demo``, tracking and the dashboard's rehearsals on the simulated clock (as fast as
possible, or paced).  The same watchdogs (controlcore.safety) run in all of them, so a fault that stops the
core stops a rehearsal at the same tick and with the same words.

The loop knows nothing of Zenoh, files or the backend: every tick it hands a ``TickRecord`` to its
listener, and a ``Transition``, ``EvaderChange``, ``SessionOpened`` or ``SessionClosed`` when one happens.

States (``RunState``): idle -> loaded -> [approaching ->] running <-> paused -> stopping -> stopped;
running -> finished; any moving state -> faulted on a watchdog or a controller fault; any -> stopped on
e-stop.  ``approaching`` runs only with an approach planner (a checked path from the measured pose to the
profile's first one) and a robot not yet at that pose; else start goes straight to running.  The approach's
ticks track the planned lengths with the controller's PD+G (``follow``), under the same watchdogs, and
are recorded like the exercise's; pause holds the path, stop ramps its pace down to rest (as it ramps the
exercise's phase).  At its end the exercise starts from rest where the robot stands.  A load is accepted
again from idle, loaded, finished, stopped and faulted.

Threads: ``run`` (the loop's own thread) is the only caller of ``tick``; other threads use ``request``
(applied at the next tick boundary, the state machine's only door), ``estop`` (applied within
microseconds: it wakes the clock's wait) and ``request_safe_stop``.  On the simulated clock a single
thread may call ``apply`` and ``tick`` directly.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from controlcore.controller import Measurement, TickOutput
from controlcore.interfaces import Robot
from controlcore.safety import SafetyLimits, Watchdog

__all__ = [
    "LOADABLE",
    "MOVING",
    "ApproachPlanner",
    "Clock",
    "EvaderChange",
    "Loop",
    "LoopController",
    "RealTimeClock",
    "Record",
    "Reply",
    "RunState",
    "SessionClosed",
    "SessionOpened",
    "SimClock",
    "TickRecord",
    "Transition",
]

Array = NDArray[np.float64]

STOP_RAMP_S = 1.0  # the phase slows from full speed to a halt over this time on "stop"
STOP_REST_M_S = 1e-4  # then the reference is at rest when its speed is below this [m/s]
STOP_SETTLE_S = 2.0  # ... or the brakes close this long after the ramp whatever the reference does
# ... but never inside the singular band: the evader pushes out at zero phase rate, for at most this long
# after the ramp before the loop faults, braked where it is, saying so
STOP_SINGULAR_S = 10.0


class RunState(StrEnum):
    IDLE = "idle"
    LOADED = "loaded"
    APPROACHING = "approaching"
    RUNNING = "running"
    PAUSED = "paused"
    STOPPING = "stopping"
    FINISHED = "finished"
    STOPPED = "stopped"
    FAULTED = "faulted"


LOADABLE = frozenset({RunState.IDLE, RunState.LOADED, RunState.FINISHED, RunState.STOPPED, RunState.FAULTED})
MOVING = frozenset({RunState.APPROACHING, RunState.RUNNING, RunState.PAUSED, RunState.STOPPING})
ENDED = frozenset({RunState.FINISHED, RunState.STOPPED, RunState.FAULTED})


# ---------------------------------------------------------------- records
@dataclass(slots=True)
class TickRecord:
    """What one tick read, computed and commanded; ``out`` is None when no controller ran (not moving, or
    a watchdog faulted the tick).  ``session`` is set while a session's controller ran this tick."""

    seq: int
    t_s: float  # the drivers' clock [s]
    session: str | None
    state: RunState
    out: TickOutput | None
    q: Array
    y: Array
    wrench: Array
    y_ref: Array | None
    period_ms: float
    jitter_ms: float
    overruns: int
    fault: str | None


@dataclass(frozen=True, slots=True)
class Transition:
    t_s: float
    session: str | None
    frm: RunState
    to: RunState
    text: str
    cause: str | None = None  # set on faults and safe stops: the one sentence saying why


@dataclass(frozen=True, slots=True)
class EvaderChange:
    t_s: float
    session: str | None
    engaged: bool
    pair: tuple[int, int]  # 0-based limbs of Omega_min
    omega_min_deg: float


@dataclass(frozen=True, slots=True)
class SessionOpened:
    session: str
    t_s: float


@dataclass(frozen=True, slots=True)
class SessionClosed:
    """The session's last tick has been recorded; ``state`` is how it ended (or the loop's state at close)."""

    session: str | None
    state: RunState


Record = TickRecord | Transition | EvaderChange | SessionOpened | SessionClosed


@dataclass(frozen=True, slots=True)
class Reply:
    ok: bool
    state: RunState
    reason: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------- clocks
class RealTimeClock:
    """Absolute deadlines on CLOCK_MONOTONIC, one period apart.

    A tick that starts after its next deadline has passed skips the deadlines it missed: each is counted
    once (``missed``) and the schedule re-anchors to the latest one, so a stall is not followed by a burst of
    catch-up ticks.  ``jitter`` is the start's lateness against its (re-anchored) deadline.
    """

    realtime = True

    def __init__(self, period_s: float) -> None:
        self.period_ns = round(period_s * 1e9)
        self._deadline = 0
        self._last_start: int | None = None

    def start(self) -> None:
        self._deadline = time.monotonic_ns() + self.period_ns
        self._last_start = None

    def wait(self, wake: threading.Event) -> bool:
        """Until the next deadline; True when ``wake`` was set first (the caller clears it)."""
        while (remaining := self._deadline - time.monotonic_ns()) > 0:
            if wake.wait(remaining / 1e9):
                return True
        return False

    def begin(self) -> tuple[float, float, int]:
        """A tick starts: (period since the last start [ms], jitter [ms], deadlines missed before it)."""
        start = time.monotonic_ns()
        late = start - self._deadline
        missed = late // self.period_ns
        if missed:
            self._deadline += missed * self.period_ns
            late -= missed * self.period_ns
        period = 0.0 if self._last_start is None else (start - self._last_start) / 1e6
        self._last_start = start
        return period, late / 1e6, missed

    def end(self) -> bool:
        """The tick is done; True when it overran into the next period."""
        self._deadline += self.period_ns
        return time.monotonic_ns() > self._deadline


class SimClock:
    """Simulated time: no waiting (``speed`` 0) or paced at ``speed`` times real time (genu demo)."""

    realtime = False

    def __init__(self, period_s: float, speed: float = 0.0) -> None:
        self.period_s = period_s
        self.speed = speed
        self._t0 = 0.0
        self._k = 0

    def start(self) -> None:
        self._t0 = time.perf_counter()
        self._k = 0

    def wait(self, wake: threading.Event) -> bool:
        if self.speed > 0.0:
            pause = self._t0 + self._k * self.period_s / self.speed - time.perf_counter()
            if pause > 0.0 and wake.wait(pause):
                return True
        return wake.is_set()

    def begin(self) -> tuple[float, float, int]:
        return self.period_s * 1e3, 0.0, 0

    def end(self) -> bool:
        self._k += 1
        return False


class Clock(Protocol):
    realtime: bool

    def start(self) -> None: ...
    def wait(self, wake: threading.Event) -> bool: ...
    def begin(self) -> tuple[float, float, int]: ...
    def end(self) -> bool: ...


class LoopController(Protocol):
    """What the loop needs of a controller: controlcore.controller.Controller, or tracking.ProfileTracker."""

    rows: int
    q_demo: Array
    y_demo: Array

    @property
    def finished(self) -> bool: ...
    @property
    def progress(self) -> float: ...
    @property
    def y_ref(self) -> Array: ...
    @property
    def tau_max_n(self) -> float: ...
    def start(self, q_meas: Array) -> None: ...
    def follow(self, m: Measurement, q_ref: Array, qd_ref: Array) -> TickOutput: ...
    def update(
        self, m: Measurement, dt: float, rate: float = 1.0, *, hold: bool = False, stopping: bool = False
    ) -> TickOutput: ...


class ApproachPlanner(Protocol):
    def __call__(self, y_from: Array, y_to: Array, dt_s: float) -> Iterable[Array]:
        """Per tick, the actuator lengths to servo to, from the measured pose ``y_from`` to the profile's first
        pose ``y_to``, none when the robot is already there; checked and speed-limited (controlcore.approach.
        Approacher).  Raises ValueError naming the check a path fails: the start is then refused with it."""
        ...


@dataclass
class _Command:
    verb: str
    arg: Any = None
    done: threading.Event = field(default_factory=threading.Event)
    result: Reply | None = None


# ---------------------------------------------------------------- the loop
class Loop:
    """One robot's loop.  ``now`` is the drivers' time base [s] (the simulator's clock, or
    time.monotonic for hardware); ``advance`` moves a simulated world on by one period (None on hardware)."""

    def __init__(
        self,
        robot: Robot,
        period_s: float,
        clock: Clock,
        now: Callable[[], float] = time.monotonic,
        advance: Callable[[float], None] | None = None,
        limits: SafetyLimits | None = None,
        listener: Callable[[Record], None] | None = None,
        approach: ApproachPlanner | None = None,
        end_ticks: int = 0,
    ) -> None:
        self.robot = robot
        self.dt_s = period_s
        self.clock = clock
        self.now = now
        self._advance = advance
        self._listen = listener or (lambda _record: None)
        self._approach = approach
        # ticks of control after the phase has reached the profile's last row, before finishing: the
        # simulated runs take one, so their trace has a sample per row (t = 0 .. (rows - 1) dt)
        self.end_ticks = end_ticks
        self._past_end = 0
        self.state = RunState.IDLE
        self.session: str | None = None
        self.fault: str | None = None
        self.controller: LoopController | None = None
        self._watchdog = Watchdog(limits or SafetyLimits(), math.inf)
        self._commands: queue.SimpleQueue[_Command] = queue.SimpleQueue()
        self._wake = threading.Event()
        self._estop_at: float | None = None
        self._estop_ack = threading.Event()
        self._safe_stop: str | None = None
        self._path: Array | None = None  # the approach's lengths, row 0 the measured ones
        self._path_at = 0.0  # the row (fractional while the pace ramps down) last commanded
        self._stop_rate = 1.0
        self._stop_elapsed = 0.0
        self._evader_was = False
        self._last_tau: Array | None = None
        self._last_omega = math.inf
        self._seq = 0
        self._closing_session: RunState | None = None
        self._in_tick = False
        self.stats: dict[str, Any] = {
            "ticks": 0,
            "overruns": 0,
            "missed": 0,
            "period_ms": 0.0,
            "jitter_ms": 0.0,
            "jitter_max_ms": 0.0,
        }
        self.estop_latencies_s: list[float] = []

    # ------------------------------------------------------------ running
    def run(self, closing: threading.Event) -> None:
        """Tick on the clock until ``closing`` is set; brakes on the way out, whatever happened."""
        clock = self.clock
        clock.start()
        try:
            while not closing.is_set():
                if clock.wait(self._wake):
                    self._wake.clear()
                    if self._estop_at is not None:
                        self._apply_estop()
                    continue
                self.step()
        finally:
            self.robot.brake()
            self._listen(SessionClosed(self.session, self.state))

    def step(self) -> None:
        """One tick with the clock's figures: the e-stop first, then the tick; never raises."""
        period, jitter, missed = self.clock.begin()
        stats = self.stats
        if self._estop_at is not None:
            self._apply_estop()
        stats["period_ms"] = period
        stats["jitter_ms"] = jitter
        if jitter > stats["jitter_max_ms"]:
            stats["jitter_max_ms"] = jitter
        stats["missed"] += missed
        try:
            self.tick()
        except Exception as exc:  # the loop must outlive any one tick: brake and fault instead
            self.robot.brake()
            self._in_tick = False
            self.fault = f"internal error in the control tick: {type(exc).__name__}: {exc}"
            if self.state in MOVING:
                self._transition(RunState.FAULTED, self.fault, cause=self.fault)
        stats["ticks"] += 1
        if self.clock.end():
            stats["overruns"] += 1

    def run_session(self, max_ticks: int | None = None) -> None:
        """Simulated clock, one thread: tick until the session started last has ended (or ``max_ticks``)."""
        self.clock.start()
        k = 0
        while self.state in MOVING and (max_ticks is None or k < max_ticks):
            if self.clock.wait(self._wake):
                self._wake.clear()
            self.step()
            k += 1
        self.robot.brake()

    # ------------------------------------------------------------ other threads
    def request(self, verb: str, arg: Any = None, timeout: float | None = None) -> Reply | None:
        """Have the loop thread apply a command at the next tick boundary; None if it did not in ``timeout``."""
        cmd = _Command(verb, arg)
        self._commands.put(cmd)
        if not cmd.done.wait(timeout):
            return None
        return cmd.result

    def estop(self, t_received: float, timeout: float) -> bool:
        """Brake now (on the loop thread, woken from its wait); False if the loop did not within ``timeout``."""
        self._estop_ack.clear()
        self._estop_at = t_received
        self._wake.set()
        return self._estop_ack.wait(timeout)

    def request_safe_stop(self, reason: str) -> None:
        """Stop the exercise along the DMP at the next tick (e.g. its record cannot be written any more)."""
        self._safe_stop = reason

    def wake(self) -> None:
        """Interrupt the clock's wait (the caller has set ``closing``: the loop ends at once)."""
        self._wake.set()

    # ------------------------------------------------------------ the tick
    def tick(self) -> None:
        self._in_tick = True
        robot = self.robot
        now = self.now()
        q = robot.read_positions()
        pose = robot.read_pose()
        wrench = robot.read_wrench()
        while True:
            try:
                cmd = self._commands.get_nowait()
            except queue.Empty:
                break
            cmd.result = self.apply(cmd.verb, cmd.arg, q, pose.y, now)
            cmd.done.set()
        state = self.state
        if self._safe_stop is not None and state in (RunState.RUNNING, RunState.PAUSED, RunState.APPROACHING):
            self._begin_stop(f"stopping safely: {self._safe_stop}", cause=self._safe_stop)
            state = self.state
        out: TickOutput | None = None
        ctrl = self.controller
        if state in MOVING and ctrl is not None:
            fault = self._watchdog.check(now, q, pose, wrench, self._last_tau, self._last_omega) or robot.fault()
            if fault is None:
                m = Measurement(q, pose.y, wrench.wrench)
                out = self._control(ctrl, state, m) if self._path is None else self._approach_tick(ctrl, state, m)
                if out is not None and out.status is not None:
                    fault, out = out.status, None
            if fault is not None:
                robot.brake()
                self.fault = fault
                self._transition(RunState.FAULTED, fault, cause=fault)
        if self._advance is not None:
            self._advance(self.dt_s)
        self._seq += 1
        stats = self.stats
        self._listen(
            TickRecord(
                self._seq,
                now,
                self.session if out is not None else None,
                self.state,
                out,
                q,
                pose.y,
                wrench.wrench,
                None if out is None or ctrl is None else ctrl.y_ref,
                stats["period_ms"],
                stats["jitter_ms"],
                stats["overruns"],
                self.fault,
            )
        )
        self._in_tick = False
        if self._closing_session is not None:  # after the session's last record, so its log keeps it
            self._listen(SessionClosed(self.session, self._closing_session))
            self._closing_session = None

    def _control(self, ctrl: LoopController, state: RunState, m: Measurement) -> TickOutput | None:
        """Running, paused or stopping: the controller's tick, the command, and the state it leads to."""
        robot, dt = self.robot, self.dt_s
        if state == RunState.PAUSED:
            out = ctrl.update(m, dt, hold=True)
        elif state == RunState.STOPPING:
            self._stop_rate = max(0.0, self._stop_rate - dt / STOP_RAMP_S)
            out = ctrl.update(m, dt, self._stop_rate, stopping=True)
            self._stop_elapsed += dt
        else:
            out = ctrl.update(m, dt)
        if out.status is not None:
            return out
        self._last_tau = robot.command_force(out.tau)
        self._last_omega = out.indices.omega_min_deg
        # engaged while below a threshold or while its integrators still push (eq. 25): the bare
        # threshold flag flickers as the evader holds Omega_min at its limit
        f = out.f_eva
        engaged = out.evader_active or bool(f[0] or f[1] or f[2] or f[3])
        if engaged != self._evader_was:
            self._evader_was = engaged
            ind = out.indices
            self._listen(EvaderChange(self.now(), self.session, engaged, ind.pair, ind.omega_min_deg))
        if state == RunState.STOPPING:
            # the evader (its limits raised by the controller's stop margin) and sing_pin stay on until the
            # brakes close, and they close only outside the singular band: resting in it would leave the
            # platform free to move under the patient's force with every actuator locked (sec. V.A)
            if out.evader_active:
                if self._stop_elapsed >= STOP_RAMP_S + STOP_SINGULAR_S:
                    why = (
                        f"the stop could not leave the singular band within {STOP_SINGULAR_S:g} s: "
                        f"Omega_min {out.indices.omega_min_deg:.2f} deg, |det J_D| {abs(out.indices.det_jd):.4f}"
                    )
                    out.status = why
            elif self._stop_rate == 0.0 and float(np.abs(out.qd_ref).max()) < STOP_REST_M_S:
                robot.brake()
                self._transition(RunState.STOPPED, "stopped at rest along the exercise")
            elif self._stop_elapsed >= STOP_RAMP_S + STOP_SETTLE_S:
                # a patient still pushing keeps the admittance moving the reference: brake anyway
                robot.brake()
                self._transition(RunState.STOPPED, "stopped: braked while the reference still moved")
        elif state == RunState.RUNNING and ctrl.finished:
            if self._past_end >= self.end_ticks:
                robot.brake()
                self._transition(RunState.FINISHED, "exercise completed")
            self._past_end += 1
        return out

    def _approach_tick(self, ctrl: LoopController, state: RunState, m: Measurement) -> TickOutput | None:
        """Approaching (or paused or stopping on the way): PD+G along the planned lengths; the tick after
        the last one starts the exercise from where the robot stands and runs its first control tick."""
        path, dt = self._path, self.dt_s
        assert path is not None
        last = len(path) - 1
        if state == RunState.APPROACHING and self._path_at >= last:
            self._path = None
            self._begin_running(m.q, m.y, "approach done: exercise started")
            return self._control(ctrl, RunState.RUNNING, m)
        if state == RunState.STOPPING:
            rate = self._stop_rate = max(0.0, self._stop_rate - dt / STOP_RAMP_S)
        else:
            rate = 0.0 if state == RunState.PAUSED else 1.0
        at = self._path_at = min(self._path_at + rate, last)
        i = min(int(at), last - 1)
        step = path[i + 1] - path[i]
        out = ctrl.follow(m, path[i] + (at - i) * step, (rate / dt) * step)
        if out.status is not None:
            return out
        self._last_tau = self.robot.command_force(out.tau)
        self._last_omega = out.indices.omega_min_deg
        if state == RunState.STOPPING and rate == 0.0:
            self.robot.brake()
            self._transition(RunState.STOPPED, "stopped at rest during the approach")
        return out

    # ------------------------------------------------------------ the state machine
    def apply(
        self, verb: str, arg: Any = None, q: Array | None = None, y: Array | None = None, now: float | None = None
    ) -> Reply:
        """A command at a tick boundary (the loop's thread): the state machine's only door."""
        st = self.state
        if verb in ("start", "load") and (q is None or y is None or now is None):
            q, y, now = self.robot.read_positions(), self.robot.read_pose().y, self.now()
        if verb == "status":
            ctrl = self.controller
            return Reply(
                True,
                st,
                extra={
                    "session": self.session,
                    "fault": self.fault,
                    "progress": None if ctrl is None else ctrl.progress,
                    "loop": dict(self.stats),
                },
            )
        if verb == "load":
            if st not in LOADABLE:
                return Reply(False, st, f"cannot load while {st.value}: stop the exercise first")
            controller, session = arg
            self.controller, self.session = controller, session
            self._path = None
            self.fault = None
            self._transition(RunState.LOADED, f"loaded session {session}")
            return Reply(True, self.state, extra={"session": session, "rows": controller.rows})
        if verb == "start":
            if st != RunState.LOADED:
                return Reply(False, st, f"cannot start while {st.value}: load an exercise first")
            assert self.controller is not None and self.session is not None
            assert q is not None and y is not None and now is not None
            refuse = arg(self.session) if arg is not None else None
            if refuse is not None:
                return Reply(False, st, refuse)
            path = None
            if self._approach is not None:
                try:
                    planned = np.asarray(list(self._approach(y, self.controller.y_demo[0], self.dt_s)), dtype=float)
                except ValueError as exc:  # no checked path to the first pose: the robot stays where it is
                    return Reply(False, st, f"cannot approach the exercise's first pose: {exc}")
                if len(planned):
                    # the plan starts from IK of the motion capture's pose; the encoders' small disagreement
                    # with it fades out along the path instead of being a step at its first tick
                    fade = np.linspace(1.0, 0.0, len(planned) + 1)[:, None]
                    path = np.vstack([planned[:1], planned]) + fade * (q - planned[0])  # row 0: q
            try:
                self.robot.enable()
            except Exception as exc:  # the drives refuse: say why, stay loaded
                self.robot.brake()
                return Reply(False, st, f"the actuators cannot be enabled: {exc}")
            self._watchdog.tau_max_n = self.controller.tau_max_n
            self._watchdog.reset(y, now)
            self._last_tau, self._last_omega = None, math.inf
            self._safe_stop = None
            self._listen(SessionOpened(self.session, now))
            if path is not None:
                self.controller.start(q)  # seeds the PD+G's velocity estimate; the DMP waits at rest
                self._path, self._path_at = path, 0.0
                self._transition(RunState.APPROACHING, f"session {self.session}: approaching the first pose")
            else:
                self._begin_running(q, y, f"session {self.session} started")
            return Reply(True, self.state, extra={"session": self.session})
        if verb == "pause":
            if st not in (RunState.RUNNING, RunState.APPROACHING):
                return Reply(False, st, f"cannot pause while {st.value}")
            self._transition(RunState.PAUSED, "paused")
            return Reply(True, self.state)
        if verb == "resume":
            if st != RunState.PAUSED:
                return Reply(False, st, f"cannot resume while {st.value}")
            self._transition(RunState.APPROACHING if self._path is not None else RunState.RUNNING, "resumed")
            return Reply(True, self.state)
        if verb == "stop":
            if st not in (RunState.RUNNING, RunState.PAUSED, RunState.APPROACHING):
                return Reply(False, st, f"nothing to stop while {st.value}")
            self._begin_stop("stopping along the exercise" if self._path is None else "stopping the approach")
            return Reply(True, self.state)
        return Reply(False, st, f"unknown command {verb!r}")

    def _begin_running(self, q: Array, y: Array, text: str) -> None:
        assert self.controller is not None
        self.controller.start(q)
        self._past_end = 0
        self._stop_rate = 1.0
        self._evader_was = False
        self._transition(RunState.RUNNING, text)

    def _begin_stop(self, text: str, cause: str | None = None) -> None:
        if cause is not None:
            self.fault = cause
        # a paused approach is at rest already: its stop does not set it moving again
        self._stop_rate = 0.0 if self._path is not None and self.state == RunState.PAUSED else 1.0
        self._stop_elapsed = 0.0
        self._transition(RunState.STOPPING, text, cause=cause)

    def _apply_estop(self) -> None:
        self.robot.brake()
        t = self._estop_at
        self._estop_at = None
        if t is not None:
            self.estop_latencies_s.append(time.monotonic() - t)
        if self.state != RunState.STOPPED or self.session is not None:
            self._transition(RunState.STOPPED, "e-stop")
        self._estop_ack.set()

    def _transition(self, to: RunState, text: str, cause: str | None = None) -> None:
        frm = self.state
        self.state = to
        self._listen(Transition(self.now(), self.session, frm, to, text, cause))
        if to in ENDED and frm in MOVING:
            if self._in_tick:
                self._closing_session = to
            else:
                self._listen(SessionClosed(self.session, to))
