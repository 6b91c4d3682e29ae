"""The control-core service over real Zenoh sessions on loopback: commands, state stream, faults, log."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from controlcore import wire
from controlcore.service import CoreService, ServiceConfig, zenoh_config
from controlcore.sessionlog import read_log
from controlcore.tables import lab_table
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec

T1 = lab_table("T1")
ROBOT = "testbot"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Core:
    """A running core (simulated robot) and a client session connected to it."""

    def __init__(self, tmp: Path, y0=T1[0], patient: PatientSpec | None = None) -> None:
        port = free_port()
        self.robot = SimRobot(y0, patient or PatientSpec(), seed=1)
        self.log_dir = tmp / "logs"
        self.service = CoreService(
            self.robot,
            ServiceConfig(robot=ROBOT, log_dir=self.log_dir),
            zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]),
            advance=self.robot.advance,
            clock=lambda: self.robot.time_s,
        )
        self.service.start()
        self.z = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
        self.states: list[dict] = []
        self.events: list[dict] = []
        self._lock = threading.Lock()
        self.z.declare_subscriber(f"genu/{ROBOT}/state", lambda s: self._add(self.states, s))
        self.z.declare_subscriber(f"genu/{ROBOT}/events", lambda s: self._add(self.events, s))
        deadline = time.monotonic() + 10
        while not self.states and time.monotonic() < deadline:
            time.sleep(0.01)
        assert self.states, "no state publication within 10 s"

    def _add(self, into: list, sample: zenoh.Sample) -> None:
        with self._lock:
            into.append(json.loads(sample.payload.to_bytes()))

    def cmd(self, verb: str, payload: dict | None = None, timeout: float = 5.0) -> dict:
        body = None if payload is None else json.dumps(payload)
        replies = list(self.z.get(f"genu/{ROBOT}/cmd/{verb}", payload=body, timeout=timeout))
        assert len(replies) == 1 and replies[0].ok is not None, replies
        return json.loads(replies[0].ok.payload.to_bytes())

    def last_event(self, kind: str, timeout: float = 5.0) -> dict:
        """The newest event of ``kind``, waited for: events and states are separate keys, so a state saying
        faulted may arrive before the fault's event."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                found = [e for e in self.events if e["kind"] == kind]
            if found:
                return found[-1]
            time.sleep(0.01)
        raise AssertionError(f"no {kind!r} event within {timeout} s")

    def wait_state(self, state: str, timeout: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if self.states and self.states[-1]["state"] == state:
                    return self.states[-1]
            time.sleep(0.01)
        raise AssertionError(f"state {state!r} not reached; last {self.states[-1]['state']!r}")

    def close(self) -> None:
        self.z.close()
        self.service.close()


@pytest.fixture
def core(tmp_path):
    c = Core(tmp_path)
    yield c
    c.close()


def load(core: Core, session: str, rows: int = 300, **extra) -> dict:
    return core.cmd("load", {"session": session, "profile": T1[:rows].tolist(), **extra})


def test_state_stream_schema_and_liveliness(core):
    msg = core.states[-1]
    assert msg["v"] == wire.SCHEMA_VERSION and msg["robot"] == ROBOT and msg["state"] == "idle"
    for key in (
        "t_s",
        "seq",
        "y",
        "q",
        "omega_deg",
        "omega_min_deg",
        "pair",
        "det_jd",
        "wrench",
        "f_eva",
        "f_adm",
        "period_ms",
        "jitter_ms",
        "fault",
    ):
        assert key in msg
    assert msg["omega_min_deg"] == pytest.approx(3.742, abs=0.05)  # the lab's start pose, measured
    alive = list(core.z.liveliness().get(f"genu/{ROBOT}/alive", timeout=2.0))
    assert len(alive) == 1 and str(alive[0].ok.key_expr) == f"genu/{ROBOT}/alive"


def test_a_session_runs_to_its_end_and_the_log_holds_every_tick(core):
    r = load(core, "s-end", rows=250)
    assert r["ok"] and r["state"] == "loaded" and r["rows"] == 250
    assert core.cmd("start")["ok"]
    core.wait_state("finished")
    states = [s for s in core.states if s["session"] == "s-end"]
    assert states and all(s["state"] == "running" for s in states[:-1])
    time.sleep(0.2)
    log = read_log(core.log_dir / "s-end.csv")
    assert log.complete and log.columns == wire.LOG_COLUMNS
    seqs = [int(r[0]) for r in log.rows]
    assert seqs == list(range(len(seqs))) and 245 <= len(seqs) <= 252
    kinds = [(e["kind"], e.get("to")) for e in core.events]
    assert ("state", "loaded") in kinds and ("state", "running") in kinds and ("state", "finished") in kinds
    # every published tick of the session is in the log, in order; the stream itself may drop a few under
    # load (telemetry, by design), the log none
    logged_t = [r[1] for r in log.rows]
    published_t = [f"{s['t_s']:.6f}" for s in states]
    assert set(published_t) <= set(logged_t) and published_t == sorted(published_t, key=logged_t.index)
    assert len(published_t) >= 0.9 * len(logged_t)


def test_commands_that_do_not_fit_the_state_are_refused_with_a_reason(core):
    for verb in ("start", "pause", "resume", "stop"):
        r = core.cmd(verb)
        assert r["ok"] is False and r["state"] == "idle" and r["reason"]
    assert load(core, "s-a")["ok"]
    assert core.cmd("start")["ok"]
    r = load(core, "s-b")
    assert not r["ok"] and "stop the exercise first" in r["reason"]
    assert core.cmd("resume")["ok"] is False
    assert core.cmd("pause")["ok"] and core.cmd("pause")["ok"] is False
    assert core.cmd("resume")["ok"]
    st = core.cmd("status")
    assert st["ok"] and st["state"] == "running" and st["session"] == "s-a" and 0.0 < st["progress"] < 1.0


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (None, "JSON payload"),
        ({"session": "bad/id", "profile": T1[:10].tolist()}, "session id"),
        ({"session": "ok", "profile": [[1, 2, 3]] * 5}, "profile must be a table"),
        ({"session": "ok", "profile": (np.tile([0.15, 0.78, 0.4, 0.0], (5, 1))).tolist()}, "q13"),
        ({"session": "ok", "profile": T1[:10].tolist(), "dt_s": 0.02}, "period"),
        ({"session": "ok", "profile": T1[:10].tolist(), "force": [[0, 0, 0, 0]] * 9}, "9 rows"),
        ({"session": "ok", "profile": T1[:10].tolist(), "params": {"gain_adm": [1, 2]}}, "gain_adm"),
    ],
)
def test_load_refuses_bad_requests(core, payload, reason):
    r = core.cmd("load", payload)
    assert r["ok"] is False and reason in r["reason"] and r["state"] == "idle"


def test_pause_holds_and_stop_decelerates_along_the_exercise_to_rest(core):
    assert load(core, "s-stop", rows=2000)["ok"] and core.cmd("start")["ok"]
    time.sleep(0.6)
    assert core.cmd("pause")["ok"]
    time.sleep(0.3)
    a = core.states[-1]["q_ref"]
    time.sleep(0.3)
    b = core.states[-1]
    assert b["state"] == "paused" and np.allclose(a, b["q_ref"])  # reference frozen
    assert core.cmd("resume")["ok"]
    time.sleep(0.3)
    assert core.cmd("stop")["ok"]
    final = core.wait_state("stopped", timeout=10)
    stopping = [s for s in core.states if s["state"] == "stopping"]
    assert len(stopping) >= 90  # about STOP_RAMP_S at 100 Hz: not a jump
    assert final["fault"] is None
    time.sleep(0.2)
    assert read_log(core.log_dir / "s-stop.csv").complete


def test_estop_brakes_within_one_tick_p99_over_100_trials(core):
    latencies, answers = [], []
    for k in range(100):
        assert load(core, f"s-e{k}", rows=300)["ok"] and core.cmd("start")["ok"]
        time.sleep(0.02 + 0.013 * (k % 7) / 7)  # land anywhere within a period
        t0 = time.monotonic()
        r = core.cmd("estop")
        answers.append(time.monotonic() - t0)
        assert r["ok"] and r["state"] == "stopped"
        latencies.append(core.service.estop_latencies_s[-1])
    # the reply crosses Zenoh's threads and the loop's: judged on its median (a loaded host delays a few)
    assert np.median(answers) < 0.05 and max(answers) < 0.5, f"answers median {np.median(answers):.3f} s"
    p99 = float(np.percentile(latencies, 99))
    print(f"e-stop: query received -> brake, median {np.median(latencies) * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms")
    assert p99 <= 0.010


@pytest.mark.parametrize(
    ("fault", "cause"),
    [
        ("pose_frozen", "stale pose"),
        ("wrench_frozen", "stale wrench"),
        ("pose_nan", "invalid pose"),
        ("wrench_nan", "force/torque"),
        ("encoder_nan", "encoder"),
    ],
)
def test_sensor_faults_stop_the_robot_and_name_the_cause_within_50_ms(core, fault, cause):
    assert load(core, f"s-{fault}", rows=3000)["ok"] and core.cmd("start")["ok"]
    time.sleep(0.3)
    t_inject = core.robot.time_s
    setattr(core.robot.faults, fault, True)
    st = core.wait_state("faulted", timeout=5)
    assert cause in st["fault"]
    event = core.last_event("fault")
    assert cause in event["text"]
    reaction = event["t_s"] - t_inject  # simulated time: the loop's own clock
    print(f"fault {fault}: {cause!r} after {reaction * 1e3:.0f} ms")
    stale = 0.05 if "stale" in cause else 0.0
    assert reaction - stale <= 0.05 + 1e-9
    assert core.robot._plant.braked


def test_omega_min_below_half_a_degree_without_the_evader_faults(tmp_path):
    # T1 from 11 s, the robot at rest on its pose there: Omega_min crosses 2 deg at 14.4 s and 0.5 deg at
    # 17.2 s of T1 without the evader (genu experiment T1 --evader off), so the fault comes about 6 s in
    start = 1100
    core = Core(tmp_path, y0=T1[start])
    try:
        params = {"evader_enabled": False, "sing_pin_enabled": False}
        assert core.cmd("load", {"session": "s-sing", "profile": T1[start:].tolist(), "params": params})["ok"]
        assert core.cmd("start")["ok"]
        st = core.wait_state("faulted", timeout=60)
        assert "Omega_min" in st["fault"] and "not recovering" in st["fault"]
        assert st["omega_min_deg"] < 0.5 and st["pair"] == [3, 4]  # limbs 3 and 4, as in the paper
    finally:
        core.close()


def test_the_log_is_served_over_zenoh_in_pages(core):
    assert load(core, "s-log", rows=200)["ok"] and core.cmd("start")["ok"]
    core.wait_state("finished")
    time.sleep(0.2)
    rows, start = [], 0
    while start is not None:
        replies = list(core.z.get(f"genu/{ROBOT}/log/s-log?from={start}", timeout=5))
        page = json.loads(replies[0].ok.payload.to_bytes())
        assert page["ok"] and page["columns"] == wire.LOG_COLUMNS
        rows += page["rows"].split("\n") if page["rows"] else []
        start = page["next"]
    assert page["complete"] and len(rows) >= 195
    missing = json.loads(next(iter(core.z.get(f"genu/{ROBOT}/log/nope", timeout=5))).ok.payload.to_bytes())
    assert missing["ok"] is False and "no log" in missing["reason"]


def test_a_session_id_is_never_reused(core):
    assert load(core, "s-once", rows=100)["ok"] and core.cmd("start")["ok"]
    core.wait_state("finished")
    assert load(core, "s-once", rows=100)["ok"]
    r = core.cmd("start")
    assert r["ok"] is False and "already has a log" in r["reason"]


def _fault_reaction(core: Core, session: str, inject, cause: str, profile=None, params=None) -> float:
    payload = {"session": session, "profile": (T1[:3000] if profile is None else profile).tolist()}
    if params:
        payload["params"] = params
    r = core.cmd("load", payload)
    assert r["ok"], r
    assert core.cmd("start")["ok"]
    time.sleep(0.3)
    t_inject = core.robot.time_s
    inject()
    st = core.wait_state("faulted", timeout=5)
    assert cause in st["fault"], st["fault"]
    fault = core.last_event("fault")
    assert cause in fault["text"]
    assert core.robot._plant.braked
    print(f"fault {session}: {cause!r} after {(fault['t_s'] - t_inject) * 1e3:.0f} ms")
    return fault["t_s"] - t_inject


def test_a_slipped_encoder_beyond_the_range_faults(core):
    reaction = _fault_reaction(
        core,
        "s-range",
        lambda: setattr(core.robot.faults, "encoder_offset_m", (0.0, 0.0, 0.0, 0.3)),
        "beyond its range",
    )
    assert reaction <= 0.05


def test_encoders_without_a_forward_kinematics_solution_fault(core):
    reaction = _fault_reaction(
        core,
        "s-fk",
        lambda: setattr(core.robot.faults, "encoder_offset_m", (0.0, 0.0, 0.0, 0.15)),
        "forward kinematics of the encoders failed",
    )
    assert reaction <= 0.05


def test_a_wrench_beyond_the_sensor_range_faults(core):
    def kick():
        core.robot._patient = __import__("drivers.sim.patient", fromlist=["Patient"]).Patient(
            PatientSpec(script=((0.0, (0.0, 1200.0, 0.0, 0.0)),)), T1[0]
        )

    reaction = _fault_reaction(core, "s-kick", kick, "beyond the sensor's range")
    assert reaction <= 0.05


def test_sustained_force_saturation_faults(core):
    # a drive limited to 50 N cannot carry the platform's weight on the central limb (about 90 N)
    r = core.cmd("load", {"session": "s-sat", "profile": T1[:3000].tolist(), "params": {"pdg": {"tau_max_n": 50.0}}})
    assert r["ok"], r
    assert core.cmd("start")["ok"]
    st = core.wait_state("faulted", timeout=5)
    assert "saturated" in st["fault"]
    started = [e for e in core.events if e.get("to") == "running"][-1]["t_s"]
    fault = [e for e in core.events if e["kind"] == "fault"][-1]["t_s"]
    print(f"fault s-sat: 'saturated' {(fault - started) * 1e3:.0f} ms after the start")
    assert fault - started <= 0.05 + 0.01 + 1e-9  # 50 ms of saturation, then the next tick


def test_client_mode_through_a_router(tmp_path):
    port = free_port()
    router = zenoh.open(zenoh_config(mode="router", listen=[f"tcp/127.0.0.1:{port}"]))
    robot = SimRobot(T1[0], PatientSpec(), seed=2)
    service = CoreService(
        robot,
        ServiceConfig(robot="routed", log_dir=tmp_path),
        zenoh_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]),
        advance=robot.advance,
        clock=lambda: robot.time_s,
    )
    service.start()
    client = zenoh.open(zenoh_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        got = []
        client.declare_subscriber("genu/routed/state", lambda s: got.append(json.loads(s.payload.to_bytes())))
        deadline = time.monotonic() + 10
        while len(got) < 10 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(got) >= 10 and got[-1]["robot"] == "routed"
        status = json.loads(next(iter(client.get("genu/routed/cmd/status", timeout=5))).ok.payload.to_bytes())
        assert status["ok"] and status["state"] == "idle"
    finally:
        client.close()
        service.close()
        router.close()


def test_evader_entries_and_exits_are_events_without_flicker(core):
    assert core.cmd("load", {"session": "s-evade", "profile": T1[1300:2100].tolist()})["ok"]
    assert core.cmd("start")["ok"]
    core.wait_state("finished", timeout=30)
    time.sleep(0.2)
    kinds = [e["kind"] for e in core.events if e["kind"].startswith("evader")]
    assert kinds[:1] == ["evader_enter"] and 1 <= kinds.count("evader_enter") <= 3
    assert "limbs 3 and 4" in next(e["text"] for e in core.events if e["kind"] == "evader_enter")


def test_stop_brakes_even_while_a_patient_keeps_pushing(tmp_path):
    c = Core(tmp_path, y0=lab_table("T2")[0], patient=PatientSpec(script=((0.0, (0.0, 0.0, 0.0, 6.0)),)))
    try:
        profile = np.tile(lab_table("T2")[0], (3000, 1)).tolist()
        assert c.cmd("load", {"session": "s-push", "profile": profile})["ok"] and c.cmd("start")["ok"]
        time.sleep(0.5)
        assert c.cmd("stop")["ok"]
        st = c.wait_state("stopped", timeout=10)
        stopping = [s for s in c.states if s["state"] == "stopping"]
        # the ramp plus the settle time, plus the moment the evader needs to take the leg it pushes into the
        # singular band back out of it: the brakes never close inside it
        assert len(stopping) <= 100 * (1.0 + 2.0 + 1.0)
        assert st["fault"] is None and c.robot._plant.braked and st["omega_min_deg"] >= 2.0
    finally:
        c.close()
