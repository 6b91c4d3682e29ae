"""The one control loop (controlcore.loop): the same watchdogs in the core and in a rehearsal, the deadline
accounting of the real-time clock, the approach state, and the controller's fault status on the hot path."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import zenoh

from controlcore import loop as loop_module
from controlcore.approach import Approacher, ApproachLimits, plan_approach
from controlcore.controller import Controller, ControllerConfig, Measurement
from controlcore.kinematics import evaluate_pose
from controlcore.loop import Loop, RealTimeClock, RunState, SimClock, TickRecord, Transition
from controlcore.service import CoreService, ServiceConfig, zenoh_config
from controlcore.sessionlog import read_log
from controlcore.tables import lab_table
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec
from drivers.sim.rehearse import Job, rehearse
from tests.test_service import free_port

T1 = lab_table("T1")
FREEZE_AFTER_S = 1.0


class FreezingMocap(SimRobot):
    """The simulated robot whose motion capture stops delivering 1 s into a session, at the first 50 ms
    boundary of simulated time after that (the 120 Hz and 100 Hz grids meet every 50 ms: the fault then
    meets the same sample phase in any run)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.enabled_at: float | None = None
        self.frozen_at: float | None = None

    def enable(self) -> None:
        super().enable()
        if self.enabled_at is None:
            self.enabled_at = self.time_s

    def advance(self, dt_s: float) -> None:
        super().advance(dt_s)
        t = self.time_s
        if self.frozen_at is None and self.enabled_at is not None and t >= self.enabled_at + FREEZE_AFTER_S:
            if round(t * 1000) % 50 == 0:
                self.faults.pose_frozen = True
                self.frozen_at = t


def test_a_stale_pose_faults_a_rehearsal_exactly_as_it_faults_the_core(tmp_path):
    profile = T1[:600]
    # the rehearsal: the worker's own function, on the robot above
    rehearsal_robot = FreezingMocap(profile[0], PatientSpec.relaxed_leg(), seed=1)
    seen: list = []
    job = Job.from_json({"position": profile.tolist(), "patient": "leg", "evader": True, "seed": 1})
    out = rehearse(job, on_record=seen.append, robot=rehearsal_robot)
    r_fault = next(r for r in seen if isinstance(r, Transition) and r.to == RunState.FAULTED)
    r_ticks = [r for r in seen if isinstance(r, TickRecord) and r.out is not None]

    # the core: the same robot behind Zenoh, commanded as the backend does
    port = free_port()
    core_robot = FreezingMocap(profile[0], PatientSpec.relaxed_leg(), seed=1)
    service = CoreService(
        core_robot,
        ServiceConfig(robot="stalebot", log_dir=tmp_path / "logs"),
        zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]),
        advance=core_robot.advance,
        clock=lambda: core_robot.time_s,
    )
    service.start()
    z = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    events: list[dict] = []
    got_fault = threading.Event()

    def on_event(sample: zenoh.Sample) -> None:
        ev = json.loads(sample.payload.to_bytes())
        events.append(ev)
        if ev["kind"] == "fault":
            got_fault.set()

    try:
        z.declare_subscriber("genu/stalebot/events", on_event)

        def cmd(verb: str, payload: dict | None = None) -> dict:
            body = None if payload is None else json.dumps(payload)
            replies = list(z.get(f"genu/stalebot/cmd/{verb}", payload=body, timeout=5.0))
            return json.loads(replies[0].ok.payload.to_bytes())

        assert cmd("load", {"session": "s-stale", "profile": profile.tolist()})["ok"]
        assert cmd("start")["ok"]
        assert got_fault.wait(20.0), events
        c_fault = next(e for e in events if e["kind"] == "fault")
        assert service.state == RunState.FAULTED and core_robot._plant.braked
    finally:
        z.close()
        service.close()

    # the same watchdog, the same sentence, the same reaction on the simulated clock
    assert r_fault.text.startswith("stale pose: no motion-capture sample for")
    assert c_fault["text"] == r_fault.text == r_fault.cause == c_fault["cause"]
    assert c_fault["t_s"] - core_robot.frozen_at == pytest.approx(r_fault.t_s - rehearsal_robot.frozen_at, abs=1e-9)
    assert 0.05 < r_fault.t_s - rehearsal_robot.frozen_at <= 0.05 + 0.01 + 1e-9  # stale at 50 ms, the next tick
    # and the rehearsal reports it as the run's end, braked, before the profile's end
    assert out["result"]["diverged"] is True and out["result"]["diverged_reason"] == r_fault.text
    assert rehearsal_robot._plant.braked and len(r_ticks) < len(profile)
    assert FREEZE_AFTER_S <= len(r_ticks) * 0.01 <= FREEZE_AFTER_S + 0.2


def test_a_stall_counts_each_missed_deadline_once_and_re_anchors(monkeypatch):
    now = [0]
    monkeypatch.setattr(loop_module.time, "monotonic_ns", lambda: now[0])
    ms = 1_000_000
    clock = RealTimeClock(0.01)
    clock.start()  # first deadline at 10 ms
    now[0] = 35 * ms  # the thread was held 25 ms past it: the 10 and 20 ms deadlines are gone
    _, jitter, missed = clock.begin()
    assert (missed, jitter) == (2, pytest.approx(5.0))
    now[0] = 36 * ms
    assert clock.end() is False  # the tick ends before the next deadline (40 ms): no catch-up burst
    now[0] = 40 * ms
    _, jitter, missed = clock.begin()
    assert (missed, jitter) == (0, 0.0)
    now[0] = 52 * ms
    assert clock.end() is True  # this one overran its period
    _, jitter, missed = clock.begin()
    assert (missed, jitter) == (0, pytest.approx(2.0))  # late against the 50 ms deadline, none missed


def _planned_approach(y_from: np.ndarray, y_to: np.ndarray, dt_s: float) -> list[np.ndarray]:
    """The checked minimum-jerk path (controlcore.approach), then half a second holding its end."""
    lengths = plan_approach(y_from, y_to, dt_s).lengths
    return [*lengths, *[lengths[-1]] * 50]


def test_with_a_planner_start_approaches_the_first_pose_then_runs():
    profile = T1[700:1100]  # starts 7 s into T1: 39 mm on one actuator from the rest pose at T1[0]
    robot = SimRobot(T1[0], PatientSpec(), seed=0)
    states: list[RunState] = []
    listen = lambda r: states.append(r.to) if isinstance(r, Transition) else None  # noqa: E731
    loop = Loop(
        robot, 0.01, SimClock(0.01), now=lambda: robot.time_s, advance=robot.advance, listener=listen,
        approach=_planned_approach,
    )  # fmt: skip
    ctrl = Controller(profile)
    assert loop.apply("load", (ctrl, "s-approach")).ok
    assert loop.apply("start").state == RunState.APPROACHING
    gap0 = float(np.abs(robot.read_positions() - ctrl.q_demo[0]).max())
    steps = len(_planned_approach(robot.read_pose().y, ctrl.y_demo[0], 0.01))
    loop.run_session(max_ticks=steps + 1)  # every target, then the tick that finds the path done
    assert states[:3] == [RunState.LOADED, RunState.APPROACHING, RunState.RUNNING]
    gap = float(np.abs(robot.read_positions() - ctrl.q_demo[0]).max())
    assert gap0 > 0.005 and gap < 0.1 * gap0
    loop.run_session()
    assert loop.state == RunState.FINISHED and loop.fault is None
    # a first pose the planner refuses (its straight path crosses the singularity): start refused, nothing moves
    far = Loop(robot, 0.01, SimClock(0.01), now=lambda: robot.time_s, approach=_planned_approach)
    assert far.apply("load", (Controller(T1[2200:2600]), "s-far")).ok
    r = far.apply("start")
    assert not r.ok and r.state == RunState.LOADED and "Omega_min" in (r.reason or "")


def test_a_controller_fault_is_a_status_and_the_loop_faults_on_it():
    ctrl = Controller(T1[:100], None, ControllerConfig())
    robot = SimRobot(T1[0], PatientSpec(), seed=0)
    ctrl.start(robot.read_positions())
    m = Measurement(robot.read_positions(), robot.read_pose().y, robot.read_wrench().wrench)
    out = ctrl.update(m, 0.02)
    assert out.status is not None and "period" in out.status and not out.tau.any()
    assert ctrl.update(m, 0.01).status is None
    out = ctrl.update(Measurement(m.q, m.y, np.full(6, np.nan)), 0.01)  # what a watchdog would have caught
    assert out.status is not None and "not finite" in out.status and not out.tau.any()
    # in the loop: the period the loop runs at is not the controller's: faulted at once, braked, said why
    loop = Loop(robot, 0.02, SimClock(0.02), now=lambda: robot.time_s, advance=robot.advance)
    assert loop.apply("load", (Controller(T1[:100]), "s-dt")).ok and loop.apply("start").ok
    t0 = time.perf_counter()
    loop.run_session()
    assert time.perf_counter() - t0 < 5.0
    assert loop.state == RunState.FAULTED and "dt_s" in loop.fault and robot._plant.braked


def _t1_stopped_at(stop_s: float, config: ControllerConfig | None = None, approach=None):
    """T1 on the simulated clock, ``stop`` at ``stop_s`` in its singular stretch (15-36 s), ticked until the
    loop has ended; the loop, the robot and the records of the stop."""
    robot = SimRobot(T1[0], PatientSpec(), seed=0)
    records: list = []
    loop = Loop(
        robot, 0.01, SimClock(0.01), now=lambda: robot.time_s, advance=robot.advance, listener=records.append,
        approach=approach,
    )  # fmt: skip
    robot.tare()
    assert loop.apply("load", (Controller(T1, None, config), "s-stop")).ok and loop.apply("start").ok
    loop.clock.start()
    for _ in range(round(stop_s / 0.01)):
        loop.step()
    first = len(records)
    assert loop.apply("stop").state == RunState.STOPPING
    for _ in range(2000):
        if loop.state != RunState.STOPPING:
            break
        loop.step()
    return loop, robot, records[first:]


@pytest.mark.parametrize("stop_s", [20.0, 25.0])
def test_a_stop_in_the_singular_stretch_rests_outside_the_band(stop_s):
    loop, robot, records = _t1_stopped_at(stop_s)
    assert loop.state == RunState.STOPPED and loop.fault is None and robot._plant.braked
    ticks = [r.out for r in records if isinstance(r, TickRecord) and r.out is not None]
    # the evader went on pushing while the phase halted (it was in the band when the stop began)
    assert ticks[0].evader_active and np.abs(ticks[-1].f_eva).max() > 1.0
    assert ticks[-1].phase == pytest.approx(ticks[len(ticks) // 2].phase)  # the exercise itself halted
    # the brakes closed outside the band: Omega_min at rest over the next half second, with the mocap's noise
    rest = []
    for _ in range(50):
        robot.advance(0.01)
        rest.append(evaluate_pose(robot.read_pose().y).omega_min_deg)
    print(f"T1 stopped at {stop_s:g} s: at rest after {len(ticks) * 0.01:.2f} s, Omega_min {min(rest):.3f} deg")
    assert min(rest) >= 2.0 and abs(evaluate_pose(robot.read_pose().y).det_jd) >= 0.015


def test_a_stop_that_cannot_leave_the_singular_band_in_time_faults_saying_so(monkeypatch):
    monkeypatch.setattr(loop_module, "STOP_SINGULAR_S", 0.5)  # the evader needs about 3 s to push out at 20 s
    loop, robot, records = _t1_stopped_at(20.0)
    assert loop.state == RunState.FAULTED and robot._plant.braked
    assert loop.fault.startswith("the stop could not leave the singular band within 0.5 s: Omega_min ")
    stopping = [r for r in records if isinstance(r, TickRecord) and r.state == RunState.STOPPING]
    assert len(stopping) == pytest.approx(100 * (loop_module.STOP_RAMP_S + 0.5), abs=2)


T2 = lab_table("T2")


def test_t2_started_where_t1_was_stopped_approaches_at_the_speed_limits_first(tmp_path):
    """The issue's case: T2 loaded and started where a T1 was stopped 20 s in (317 mm/s and 115 deg/s, 427 N
    in the first ticks without an approach)."""
    loop, robot, records = _t1_stopped_at(20.0, approach=Approacher())
    assert loop.state == RunState.STOPPED  # T1's own start was at its first pose: no approach
    assert not any(isinstance(r, Transition) and r.to == RunState.APPROACHING for r in records)
    # T2, through the core's own telemetry and log writer, so the approach's rows are in the session log
    service = CoreService(robot, ServiceConfig(robot="approachbot", log_dir=tmp_path), zenoh.Config())
    loop._listen = records.append
    ctrl = Controller(T2[:600])
    assert loop.apply("load", (ctrl, "s-t2")).ok
    first = len(records)
    assert loop.apply("start").state == RunState.APPROACHING
    for _ in range(3000):
        loop.step()
        if loop.state == RunState.RUNNING and ctrl.dmp.n >= 200:
            break
    ticks = [r for r in records[first:] if isinstance(r, TickRecord)]
    approach = [r for r in ticks if r.state == RunState.APPROACHING]
    assert ticks[len(approach)].state == RunState.RUNNING and all(r.out is not None for r in ticks)
    assert np.abs(approach[0].out.q_ref - approach[0].q).max() < 1e-5  # from the measured lengths: no step
    # the measured pose's speed over 100 ms windows, the motion capture's noise included (over 50 ms it alone
    # reaches 0.8 deg/s on theta and psi)
    y = np.array([r.y for r in approach])
    speed = np.abs(y[10:] - y[:-10]) / 0.1
    peak_mm_s, peak_deg_s = 1e3 * speed[:, :2].max(), np.degrees(speed[:, 2:].max())
    tau = np.abs([r.out.tau for r in ticks])
    print(
        f"approach {len(approach) * 0.01:.2f} s: peak {peak_mm_s:.1f} mm/s, {peak_deg_s:.2f} deg/s; max actuator "
        f"force {tau[: len(approach)].max():.0f} N over it, {tau.max():.0f} N into T2's first 2 s"
    )
    assert peak_mm_s <= 20.0 and peak_deg_s <= 5.0
    assert tau.max() < 150.0  # T2's own ticks stay about the 116 N of the rest of the session
    # T2's exercise started from rest at its first pose
    start = ticks[len(approach)]
    assert np.abs(start.q - ctrl.q_demo[0]).max() < 5e-4 and np.abs(start.out.qd_ref).max() < 2e-3
    # and the approach is in the session's log, tick by tick, with its state
    for rec in records[first:]:
        service._emit(rec)
    service._telemetry.put(None)
    service._pub_state = type("Drop", (), {"put": lambda self, _payload: None})()
    service._telemetry_loop()
    log = read_log(tmp_path / "s-t2.csv")
    states = [row[2] for row in log.rows]
    assert states[: len(approach)] == ["approaching"] * len(approach) and states[len(approach)] == "running"
    assert [int(row[0]) for row in log.rows] == list(range(len(ticks)))


def test_a_start_whose_approach_fails_a_check_is_refused_with_the_reason():
    robot = SimRobot(T1[0], PatientSpec(), seed=0)
    loop = Loop(
        robot, 0.01, SimClock(0.01), now=lambda: robot.time_s, advance=robot.advance,
        approach=Approacher(ApproachLimits(max_distance_m=0.05)),
    )  # fmt: skip
    assert loop.apply("load", (Controller(T2[:300]), "s-far")).ok
    r = loop.apply("start")
    assert not r.ok and r.state == RunState.LOADED and robot._plant.braked
    assert (
        r.reason
        == "cannot approach the exercise's first pose: the approach is 90 mm in (xm, zm), beyond the 50 mm bound"
    )


def test_pause_stop_and_estop_work_during_the_approach():
    robot = SimRobot(T1[0], PatientSpec(), seed=0)
    records: list = []
    loop = Loop(
        robot, 0.01, SimClock(0.01), now=lambda: robot.time_s, advance=robot.advance, listener=records.append,
        approach=Approacher(),
    )  # fmt: skip
    assert loop.apply("load", (Controller(T1[700:1100]), "s-a")).ok  # 39 mm from T1's first pose
    assert loop.apply("start").state == RunState.APPROACHING
    loop.clock.start()
    for _ in range(100):
        loop.step()
    assert loop.apply("pause").state == RunState.PAUSED
    for _ in range(20):
        loop.step()
    held = [r.out.q_ref for r in records[-20:] if isinstance(r, TickRecord)]
    assert np.allclose(held[0], held[-1]) and np.abs(held[-1] - robot.read_positions()).max() < 1e-3
    assert loop.apply("resume").state == RunState.APPROACHING  # not the exercise: it has not begun
    for _ in range(20):
        loop.step()
    assert loop.apply("stop").state == RunState.STOPPING
    n = 0
    while loop.state == RunState.STOPPING:
        loop.step()
        n += 1
    assert loop.state == RunState.STOPPED and robot._plant.braked and n == pytest.approx(100, abs=2)  # the ramp
    assert [r.text for r in records if isinstance(r, Transition)][-1] == "stopped at rest during the approach"
    # e-stop: braked at the next tick boundary, whatever the approach was doing
    assert loop.apply("load", (Controller(T1[0:300]), "s-b")).ok and loop.apply("start").ok
    for _ in range(50):
        loop.step()
    assert loop.state == RunState.APPROACHING
    loop.estop(time.monotonic(), 0.0)
    loop.step()
    assert loop.state == RunState.STOPPED and robot._plant.braked
