"""Faults of a sensor peer on a running session (issue 7): a peer that stops, floods, or sends garbage.

A real session runs through the control core (``CoreService``, Zenoh on loopback) on the hybrid robot of
``tests.netsim``: the simulator's plant, actuators and encoders, with the pose over NatNet/UDP
(``NatNetClient`` <- ``SimNatNetServer``) and the wrench over RDT/UDP (``NetFTClient`` <- an ``RDTPeer``),
both peers streaming the plant's true pose and the leg's true wrench from a process of their own.  As on
the lab robot, the clients stamp samples with ``time.monotonic()`` at reception, so the core runs on
``clock=time.monotonic`` and steps the plant by one period per tick (see ``tests.netsim``): every time here
(events, the log's ``t_s``, the peers' send times, the reads) is on that one clock.  During each test the
core's process runs at SCHED_FIFO where the OS allows it (``tests.netsim.Realtime``: on a loaded machine a
receiver thread at normal priority is kept off the CPU for longer than the 50 ms stale threshold).

Each test injects its fault mid-exercise (a slice of the lab's T1 table, after 0.5 s of it) and asserts on
measured values; the figures are printed (``pytest -s``).  Timing bounds are the requirement's (the stale
watchdog at 50 ms, its reaction within 50 ms more), not tighter, so a loaded 2-core machine passes.
"""

from __future__ import annotations

import json
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from controlcore.safety import SafetyLimits
from controlcore.service import CoreService, ServiceConfig, zenoh_config
from controlcore.sessionlog import LogContent, read_log
from controlcore.tables import lab_table
from drivers.natnet import Y_UP_TO_F, NatNetClient, NatNetConfig
from drivers.netft import NetFTClient, NetFTConfig
from drivers.sim.patient import PatientSpec
from tests.natnet_server import FRAMEOFDATA, Body, frame_payload, mocap_pose_from_platform, pack
from tests.netsim import FT_RATE_HZ, MOCAP_RATE_HZ, NetSimRobot, PeerProcess, Realtime, ages_s
from tests.rdt_peer import encode_record
from tests.test_service import free_port

T1 = lab_table("T1")
ROBOT = "netbot"
DT_S = 0.01
STALE_S = SafetyLimits().stale_s  # 50 ms: no sample for this long is a fault
REACTION_S = 0.05  # ... which must stop the robot within 50 ms more
SENSORS = {"pose": ("stale pose", "motion-capture"), "wrench": ("stale wrench", "force/torque")}


class NetCore:
    """The core on the hybrid robot, and a Zenoh client sending its commands and collecting its events."""

    def __init__(self, tmp: Path, peers: PeerProcess) -> None:
        self.robot = NetSimRobot(peers, T1[0], PatientSpec.relaxed_leg(), seed=3).connect()
        self.log_dir = tmp / "logs"
        port = free_port()
        try:
            # clock: time.monotonic (the default), the clients' time base, as for drivers.lab
            self.service = CoreService(
                self.robot,
                ServiceConfig(robot=ROBOT, log_dir=self.log_dir),
                zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]),
                advance=self.robot.advance,
            )
            self.service.start()
        except BaseException:
            self.robot.close()
            raise
        self.z = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
        self.events: list[dict] = []
        self.session: str | None = None
        self._lock = threading.Lock()
        self.z.declare_subscriber(f"genu/{ROBOT}/events", self._add)
        assert self.cmd("status")["state"] == "idle"

    def _add(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.events.append(json.loads(sample.payload.to_bytes()))

    def cmd(self, verb: str, payload: dict | None = None) -> dict:
        body = None if payload is None else json.dumps(payload)
        replies = list(self.z.get(f"genu/{ROBOT}/cmd/{verb}", payload=body, timeout=5.0))
        assert len(replies) == 1 and replies[0].ok is not None, replies
        return json.loads(replies[0].ok.payload.to_bytes())

    def run(self, session: str, rows: int, settle_s: float = 0.5, attempts: int = 3) -> tuple[float, str]:
        """Load T1[:rows] and start it; once it has run ``settle_s`` cleanly, returns (start time, session).

        The run-up is only the test's precondition: if the machine stalls the core into a fault before
        anything is injected (seen at load 8 and more, another copy of this module running), it starts
        over under a new session id, and says so."""
        for attempt in range(attempts):
            sid = session if attempt == 0 else f"{session}-r{attempt}"
            r = self.cmd("load", {"session": sid, "profile": T1[:rows].tolist()})
            assert r["ok"], r
            assert self.cmd("start")["ok"]
            assert wait(lambda: self.event(to="running", session=sid) is not None)  # noqa: B023
            time.sleep(settle_s)
            if self.service.state == "running" and self.service.fault is None:
                self.session = sid
                return self.event(to="running", session=sid)["t_s"], sid  # type: ignore[index]
            print(f"\n{sid}: faulted in the run-up, before any injection ({self.service.fault}): again")
            assert wait(lambda: self.service.state in ("faulted", "stopped", "finished"))
        raise AssertionError(f"{session}: no clean run-up in {attempts} attempts: {self.service.fault}")

    def event(self, kind: str | None = None, to: str | None = None, session: str | None = None) -> dict | None:
        with self._lock:
            for e in reversed(self.events):
                if (kind is None or e["kind"] == kind) and (to is None or e.get("to") == to):
                    if session is None or e["session"] == session:
                        return e
        return None

    def faults(self) -> list[dict]:
        """The fault events of the session started last."""
        with self._lock:
            return [e for e in self.events if e["kind"] == "fault" and e["session"] == self.session]

    def wait_state(self, state: str, timeout: float) -> None:
        assert wait(lambda: self.service.state == state, timeout), (state, self.service.state, self.service.fault)

    def log(self, session: str) -> LogContent:
        path = self.log_dir / f"{session}.csv"
        assert wait(lambda: path.exists() and read_log(path).complete, 5.0), "the session log was not closed"
        return read_log(path)

    def close(self) -> None:
        self.z.close()
        self.service.close()
        self.robot.close()


def wait(pred, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            return pred()
        time.sleep(0.002)
    return True


@pytest.fixture(scope="module")
def peers(tmp_path_factory) -> Iterator[PeerProcess]:
    p = PeerProcess(tmp_path_factory.mktemp("peers"))
    with Realtime() as rt:
        granted = rt.granted
    print(f"\nSCHED_FIFO: peer process {p.realtime}, core process {granted}")
    yield p
    p.close()


@pytest.fixture
def core(tmp_path, peers) -> Iterator[NetCore]:
    with Realtime() as rt:  # the core's process as if alone on its machine: see tests.netsim
        c = NetCore(tmp_path, peers)
        rt.receivers(c.robot)
        try:
            yield c
        finally:
            c.close()


def check_log(core: NetCore, session: str, last_state: str) -> LogContent:
    """Every tick index once, in order, no gap, up to the end line with ``last_state``.

    The rows are the ticks that drove the robot: every one running, and on "finished" the last tick too
    (it still commanded the drives); the tick that faults only brakes, so a faulted log ends on the last
    running tick and its end line."""
    log = core.log(session)
    seqs = [int(r[0]) for r in log.rows]
    assert seqs == list(range(len(seqs))), "the session log has a gap or a repeat"
    states = [r[log.columns.index("state")] for r in log.rows]
    running = states[:-1] if last_state == "finished" else states
    assert set(running) == {"running"} and states[-1] in ("running", last_state), (states[:3], states[-3:])
    t = np.array([float(r[1]) for r in log.rows])
    assert np.all(np.diff(t) > 0.0)
    end = (core.log_dir / f"{session}.csv").read_text().rstrip("\n").rsplit("\n", 1)[-1]
    assert end == f"# end ticks={len(seqs)} state={last_state}", end
    return log


def check_braked(core: NetCore) -> float:
    """The drives are braked and the platform at rest (the plant's own state); returns its largest speed."""
    assert core.robot.braked
    q0 = core.robot.read_positions()
    time.sleep(0.2)  # the loop keeps stepping the braked plant
    q1 = core.robot.read_positions()
    speed = float(np.abs(core.robot.truth[2]).max())  # m/s, m/s, rad/s, rad/s
    assert np.abs(q1 - q0).max() <= 2e-6, q1 - q0  # the encoders do not move (1 µm resolution)
    assert speed < 1e-4
    assert np.all(core.robot.command_force(np.full(4, 200.0)) == 0.0)  # commands ignored until enable()
    return speed


def check_stale_fault(core: NetCore, sensor: str, last_sent: Callable[[], float], t_start: float, session: str) -> dict:
    """A controlled stop naming the stale sensor within REACTION_S of the threshold, a whole log, brakes.

    ``last_sent()`` is when the peer sent its last valid sample (read once the core has faulted)."""
    cause, what = SENSORS[sensor]
    core.wait_state("faulted", 5.0)
    assert wait(lambda: bool(core.faults()))
    fault = core.faults()[-1]
    assert cause in fault["text"] and cause in fault["cause"] and what in fault["text"], fault
    assert fault["from"] == "running" and fault["to"] == "faulted" and fault["session"] == session
    assert len(core.faults()) == 1
    other = next(c for s, (c, _) in SENSORS.items() if s != sensor)
    assert other not in fault["text"]  # the other sensor kept streaming
    status = core.cmd("status")
    assert status["state"] == "faulted" and cause in status["fault"] and status["session"] == session
    t_last = last_sent()
    assert t_start < t_last < fault["t_s"]
    reaction = fault["t_s"] - t_last
    log = check_log(core, session, "faulted")
    expected_ticks = round((fault["t_s"] - t_start) / DT_S)  # the faulting tick is not a row
    speed = check_braked(core)
    print(
        f"\n{session}: {cause!r} {reaction * 1e3:.1f} ms after the last valid sample was sent "
        f"(threshold {STALE_S * 1e3:.0f} ms: {1e3 * (reaction - STALE_S):+.1f} ms); {len(log.rows)} ticks "
        f"logged (expected ~{expected_ticks}), braked, platform speed {speed:.1e} (m/s, rad/s)"
    )
    assert STALE_S < reaction <= STALE_S + REACTION_S, reaction
    assert abs(len(log.rows) - expected_ticks) <= 3  # one row per period, none skipped
    return fault


def mute(robot: NetSimRobot, sensor: str) -> Callable[[], float]:
    """Stop the sensor's valid stream; returns when its last valid sample left the peer (a callable, to
    ask once the core has faulted: a record already on its way when the box was muted still goes out)."""
    if sensor == "pose":
        t_last = robot.stop_pose()
        return lambda: t_last
    robot.mute_wrench()
    return lambda: robot.sent_times()[2]


# 1. A peer that stops ----------------------------------------------------------------------------------


@pytest.mark.parametrize("sensor", ["pose", "wrench"])
def test_a_peer_that_stops_faults_on_the_stale_sensor_within_50_ms(core, sensor):
    t_start, session = core.run(f"stop-{sensor}", rows=1000)
    last_sent = mute(core.robot, sensor)
    check_stale_fault(core, sensor, last_sent, t_start, session)


# 2. A peer that floods ---------------------------------------------------------------------------------

FLOOD = 20  # x the peer's own rate ...
FLOOD_S = 2.0  # ... for this long, then
# valid packets back to back.  The mocap client parses at most ~10,000 frames/s, so it runs flat out for the
# whole of a mocap burst; at SCHED_FIFO (tests.netsim) more than ~0.5 s of that trips the kernel's RT
# throttling (95 % of a second), which stops every FIFO thread of the CPU for up to 50 ms: a stall of the
# test's set-up, not of a core on a machine of its own.  The F/T client keeps up with 20,000.
BURST = {"pose": 6_000, "wrench": 20_000}


def check_loop(core: NetCore, log: LogContent, since: float, until: float, stats0: dict) -> dict:
    """The loop's periods over [since, until) from the log's tick times, and the service's counters."""
    t = np.array([float(r[1]) for r in log.rows])
    period = np.diff(t[(t >= since) & (t < until)])
    stats = core.service.stats
    figures = {
        "median_ms": float(np.median(period) * 1e3),
        "p99_ms": float(np.percentile(period, 99) * 1e3),
        "max_ms": float(period.max() * 1e3),
        "missed": stats["missed"] - stats0["missed"],
        "overruns": stats["overruns"] - stats0["overruns"],
        "jitter_max_ms": stats["jitter_max_ms"],
        "dropped_telemetry": stats["dropped_telemetry"],
    }
    assert abs(figures["median_ms"] - 1e3 * DT_S) < 0.5, figures
    # this VM stalls a loop for 20-51 ms now and then, an empty one too (bench/bench_loop.py's baseline): a gap
    # about the stale threshold and a few missed ticks are the machine's; a flood that held the control
    # thread would show in the p99 and miss far more
    assert figures["max_ms"] < 2e3 * STALE_S, figures
    assert figures["p99_ms"] < 1e3 * DT_S + 10.0, figures
    assert figures["missed"] <= 0.05 * len(period), figures
    return figures


@pytest.mark.parametrize("sensor", ["pose", "wrench"])
def test_a_flooding_peer_is_read_newest_first_and_the_session_runs_on(core, sensor):
    rows, robot = 500, core.robot
    _, session = core.run(f"flood-{sensor}", rows)
    stats0 = dict(core.service.stats)
    nat0, ft0 = robot.mocap.stats(), robot.ft.stats
    t0 = time.monotonic()
    if sensor == "pose":
        robot.stream_pose(MOCAP_RATE_HZ * FLOOD)
        time.sleep(FLOOD_S)
        robot.stream_pose(MOCAP_RATE_HZ)
        t_burst, t1 = robot.burst_pose(BURST[sensor])
    else:
        robot.flood_wrench(FLOOD)
        time.sleep(FLOOD_S)
        robot.flood_wrench(1)
        t_burst, t1 = robot.burst_wrench(BURST[sensor])
    # no false stale sample, of either sensor
    finished = wait(lambda: core.service.state == "finished", 15.0)
    faults = [(round(f["t_s"] - t0, 3), f["text"]) for f in core.faults()]
    assert finished and not faults, f"{faults} (s from the flood's start; the burst {t_burst - t0:.3f}-{t1 - t0:.3f})"
    frames_at, records_at, _ = robot.sent_times()
    sent_at, other_at = (frames_at, records_at) if sensor == "pose" else (records_at, frames_at)
    reads, other_reads = (
        (robot.pose_reads, robot.wrench_reads) if sensor == "pose" else (robot.wrench_reads, robot.pose_reads)
    )
    n_sent = sum(1 for t in sent_at.values() if t0 <= t < t1)
    age = ages_s(reads, sent_at, t0, t1 + 0.1)
    burst_age = ages_s(reads, sent_at, t_burst, t1 + 0.1)
    other_age = ages_s(other_reads, other_at, t0, t1 + 0.1)
    nat, ft = robot.mocap.stats(), robot.ft.stats
    if sensor == "pose":
        received, parsed = nat.received - nat0.received, nat.frames - nat0.frames
        # every datagram read is accounted for: parsed, or skipped as older than 32 newer ones waiting
        assert received == parsed + nat.skipped - nat0.skipped and nat.malformed == nat0.malformed
        assert nat.errors == 0
        client = f"{received} read, {parsed} parsed, {nat.skipped - nat0.skipped} skipped"
    else:
        received, parsed = ft.received - ft0.received, ft.accepted - ft0.accepted
        assert ft.malformed == ft0.malformed and ft.stale == ft0.stale and robot.ft.fault() is None
        client = f"{received} received, {parsed} accepted, {ft.lost - ft0.lost} lost"
    log = check_log(core, session, "finished")
    loop = check_loop(core, log, t0, t1 + 0.1, stats0)
    print(
        f"\n{session}: {n_sent} valid packets in {t1 - t0:.2f} s ({n_sent / (t1 - t0):.0f}/s: {FLOOD}x for "
        f"{FLOOD_S:.0f} s, then a burst of {BURST[sensor]} in {t1 - t_burst:.2f} s); client {client}; age of "
        f"the sample the core used: median {np.median(age) * 1e3:.2f} ms, "
        f"p99 {np.percentile(age, 99) * 1e3:.2f} ms, max {age.max() * 1e3:.2f} ms (burst: max "
        f"{burst_age.max() * 1e3:.2f} ms; the other sensor: max {other_age.max() * 1e3:.2f} ms); loop {loop}; "
        f"{len(log.rows)} ticks logged of {rows} rows"
    )
    assert len(age) >= 0.9 * (t1 - t0) / DT_S  # a read every tick of the window, each of a known packet
    # the newest sample, not a backlog (before the fixes in drivers/natnet/_client.py and drivers/netft/_client.py:
    # 270 ms during the mocap burst, which also starved the F/T receiver into a stale-wrench fault; 88 ms during
    # the F/T burst, with 370 records lost in the full socket buffer)
    assert age.max() < STALE_S and other_age.max() < STALE_S
    assert rows - 5 <= len(log.rows) <= rows + 3


def test_a_natnet_backlog_is_parsed_newest_first():
    """The fix, deterministically: 200 frames waiting at once -> the newest 32 parsed, the sample the last."""
    client = NatNetClient(NatNetConfig(local_address="127.0.0.1", use_multicast=False, stream_version=(4, 1)))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        rx.bind(("127.0.0.1", 0))
        rx.setblocking(False)
        ys = [np.add(T1[0], (0.0, 0.0, 0.0, 1e-4 * n)) for n in range(201)]
        for n in range(1, 201):
            pos, quat = mocap_pose_from_platform(ys[n], Y_UP_TO_F)
            tx.sendto(pack(FRAMEOFDATA, frame_payload((4, 1), n, [Body(1, pos, quat)])), rx.getsockname())
        assert wait(lambda: select.select([rx], [], [], 0)[0] != [], 1.0)
        time.sleep(0.05)  # all 200 in the socket's buffer (33 kB)
        client._drain(rx)
    stats, (sample, diag) = client.stats(), client.latest()
    assert (stats.received, stats.frames, stats.skipped, stats.malformed, stats.errors) == (200, 32, 168, 0, 0)
    assert diag.frame_number == 200 and sample.valid
    np.testing.assert_allclose(sample.y, ys[200], atol=1e-6)


def test_an_rdt_backlog_is_converted_once():
    """The F/T fix, deterministically: 200 records waiting at once -> all sequenced, one conversion."""
    box = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with box, rx:
        box.bind(("127.0.0.1", 0))
        client = NetFTClient(NetFTConfig("127.0.0.1", port=box.getsockname()[1]))
        rx.connect(box.getsockname())
        rx.settimeout(client._poll_s)
        client._sock = rx  # connected as connect() does, the receiver not started yet
        for n in range(1, 201):
            box.sendto(encode_record(n, n, 0, (n, 0, 0, 0, 0, 0)), rx.getsockname())
        time.sleep(0.05)  # all 200 in the socket's buffer (7 kB)
        batches: list[int] = []
        use = client._on_records
        client._on_records = lambda records, now: (batches.append(len(records)), use(records, now))  # type: ignore[method-assign]
        receiver = threading.Thread(target=client._run, daemon=True)
        receiver.start()
        assert wait(lambda: client.stats.accepted == 200, 2.0), client.stats
        client._stop.set()
        receiver.join(2.0)
    assert batches[0] == 200 and client.stats.lost == 0  # before: 200 conversions, one per datagram
    assert client.last_record.rdt_sequence == 200 and client.read_wrench().wrench[0] == pytest.approx(200e-6)


# 3. A peer that sends garbage --------------------------------------------------------------------------


def test_garbage_between_valid_packets_is_counted_and_the_session_runs_on(core):
    rows, robot = 400, core.robot
    _, session = core.run("garbage-mixed", rows)
    nat0, ft0 = robot.mocap.stats(), robot.ft.stats
    t0 = time.monotonic()
    robot.garbage_start(pose=True, wrench=True, rate_hz=500.0)
    time.sleep(2.0)
    g = robot.garbage_stop()
    t1 = time.monotonic()
    core.wait_state("finished", 10.0)
    assert not core.faults() and core.service.fault is None
    assert wait(lambda: robot.mocap.stats().malformed - nat0.malformed == g["natnet"], 2.0), (g, robot.mocap.stats())
    assert wait(lambda: robot.ft.stats.malformed - ft0.malformed == g["rdt_malformed"], 2.0), (g, robot.ft.stats)
    nat, ft = robot.mocap.stats(), robot.ft.stats
    rejected_records = (ft.stale + ft.reordered) - (ft0.stale + ft0.reordered)
    assert nat.errors == 0 and robot.ft.fault() is None and robot.ft.connected
    assert rejected_records == g["rdt_absurd"] and ft.lost == ft0.lost and ft.status_latched == 0
    frames = nat.frames - nat0.frames
    assert frames >= 0.8 * MOCAP_RATE_HZ * (t1 - t0)  # the valid frames kept coming through
    assert ft.accepted - ft0.accepted >= 0.8 * FT_RATE_HZ * (t1 - t0)
    log = check_log(core, session, "finished")
    first = log.columns.index("wrench_fx")
    wrench = np.array([[float(v) for v in r[first : first + 6]] for r in log.rows])
    assert np.abs(wrench).max() < 50.0  # no 1000 N garbage record was ever taken as a reading
    frames_at, records_at, _ = robot.sent_times()
    pose_age = ages_s(robot.pose_reads, frames_at, t0, t1)
    ft_age = ages_s(robot.wrench_reads, records_at, t0, t1)
    print(
        f"\n{session}: {g['natnet']} NatNet garbage datagrams -> malformed {nat.malformed - nat0.malformed}, "
        f"errors {nat.errors}, {frames} valid frames used meanwhile; {g['rdt_malformed'] + g['rdt_absurd']} RDT "
        f"garbage datagrams -> malformed {ft.malformed - ft0.malformed}, stale+reordered {rejected_records} (of "
        f"{g['rdt_absurd']} absurd records), {ft.accepted - ft0.accepted} valid records; sample age max: pose "
        f"{pose_age.max() * 1e3:.1f} ms, wrench {ft_age.max() * 1e3:.1f} ms; {len(log.rows)} ticks logged of "
        f"{rows} rows"
    )
    assert pose_age.max() < STALE_S and ft_age.max() < STALE_S
    assert rows - 5 <= len(log.rows) <= rows + 3


@pytest.mark.parametrize("sensor", ["pose", "wrench"])
def test_garbage_only_faults_on_the_stale_sensor_within_50_ms(core, sensor):
    robot = core.robot
    t_start, session = core.run(f"garbage-only-{sensor}", rows=1000)
    nat0, ft0 = robot.mocap.stats(), robot.ft.stats
    robot.garbage_start(pose=sensor == "pose", wrench=sensor == "wrench", rate_hz=1000.0)
    time.sleep(0.05)  # garbage first, then the valid stream stops under it
    last_sent = mute(robot, sensor)
    core.wait_state("faulted", 5.0)
    time.sleep(0.1)
    g = robot.garbage_stop()
    check_stale_fault(core, sensor, last_sent, t_start, session)
    if sensor == "pose":
        assert wait(lambda: robot.mocap.stats().malformed - nat0.malformed == g["natnet"], 2.0)
        nat = robot.mocap.stats()
        assert nat.errors == 0 and robot.mocap._thread.is_alive()
        print(f"{session}: {g['natnet']} garbage datagrams, malformed {nat.malformed - nat0.malformed}")
    else:
        assert wait(lambda: robot.ft.stats.malformed - ft0.malformed == g["rdt_malformed"], 2.0)
        ft = robot.ft.stats
        rejected = (ft.stale + ft.reordered) - (ft0.stale + ft0.reordered)
        assert rejected == g["rdt_absurd"] and robot.ft.fault() is None and robot.ft.connected
        print(
            f"{session}: {g['rdt_malformed'] + g['rdt_absurd']} garbage datagrams, malformed "
            f"{ft.malformed - ft0.malformed}, stale+reordered {rejected} (of {g['rdt_absurd']} absurd records), "
            f"start requests resent {ft.start_requests - ft0.start_requests}"
        )
