"""A hybrid robot for the sensor-fault tests (a helper, not a test module): the simulator's plant,
actuators and encoders, with the pose and the wrench over the real network drivers.

``NetSimRobot`` implements ``controlcore.interfaces.Robot``:

* ``read_positions``, ``command_force``, ``command_position``, ``enable``, ``brake`` and the drives' half
  of ``fault`` are ``drivers.sim.SimRobot``'s;
* ``read_pose`` is ``drivers.natnet.NatNetClient`` (unicast, NatNet 4.1) fed by ``tests.natnet_server``'s
  ``SimNatNetServer``, streaming the plant's true pose at 120 Hz (the paper's OptiTrack rate);
* ``read_wrench`` and ``tare`` are ``drivers.netft.NetFTClient`` fed by ``RecordingRDTPeer`` (a
  ``tests.rdt_peer.RDTPeer``), streaming the leg's true wrench in {M} about Om at 1 kHz; the sensor is
  mounted at Om with {S} = {M}, so the platform wrench is the sensor wrench.

The peers run in their own process (``PeerProcess``), as Motive and the NetBox run on their own machines:
in the core's process they would share its GIL, and a stall of the test process would look like a peer
that stopped.  One peer process serves a whole test module; each robot opens a fresh server and box in it.

Clocks.  The network clients stamp every sample with ``time.monotonic()`` at reception, as on the lab
robot (``drivers.lab.LabRobot``, whose core runs on the service's default clock).  So the core must run
here on ``clock=time.monotonic`` too, or its staleness watchdog would compare two time bases: build the
``CoreService`` with ``advance=robot.advance`` and ``clock=time.monotonic`` (the default).  The plant is
still stepped by ``advance(dt)`` once per tick, on the control thread, by 10 ms of simulated time.  The
loop runs on absolute ``time.monotonic_ns`` deadlines and runs a late tick at once (its deadline moves by
one period per tick, so the missed ones are caught up back to back): simulated time = ticks x dt tracks
wall time to within the loop's jitter, and the plant moves at wall-clock speed.  The peers stream in wall
time; after each step ``advance`` writes the plant's true pose and the leg's wrench to a shared page
(``TruthBoard``, a seqlock on an mmap'd file), which each frame or record carries when it is sent.  So the
core sees the pose up to 1/120 s + one tick + loopback late, as it would the real OptiTrack's.
CLOCK_MONOTONIC is one clock for all processes of the host, so the peers' send times, the clients' receive
stamps and the core's tick and event times compare directly.

Scheduling.  The service raises only its control thread (SCHED_FIFO 50); the clients' receiver threads,
the telemetry thread and Zenoh's run at normal priority.  On this 2-core machine with other work running
(load 6 to 9, autogrouped, so nice does not help) that is not enough to measure anything: the receiver
threads waited 270 to 650 ms on the run queue per 2 s of session (the control thread 0.2 ms) and went up
to 230 ms without running, so the core rightly saw stale samples that sat in its socket buffers, and a
normal thread preempted while holding the GIL stalled the control loop too (ticks up to 170 ms apart).
So, where the OS allows it, ``Realtime`` puts every thread of the core's process at SCHED_FIFO 30 while a
test runs, and back afterwards: the core as if alone on its machine, as in the lab.  The control thread
keeps its 50; the F/T and mocap receivers get 32 and 31 (rate-monotonic), since among equal FIFO threads
one busy with a flood would keep the other off the CPU, which the normal scheduler of a real core would
not.  The peers stand for other machines, so they must not take the CPU from the core: they run at FIFO
20, below the core's threads (above them they would preempt a thread that holds the GIL, and the control
loop would wait on it).  A burst goes out in runs of BURST_CHUNK datagrams back to back with
BURST_PAUSE_S between them: once in six bursts of 20,000 sent without pauses both receivers went 60 ms
without a datagram while the control loop ran on, most likely the kernel's ksoftirqd (SCHED_OTHER, it
delivers loopback datagrams once softirqs are deferred) kept off its CPU by a FIFO sender that never
sleeps; a sender at SCHED_OTHER instead is held up by the machine's load (gaps of 50 ms in a 2.4 kHz
stream).  And the FIFO threads together must stay under the kernel's RT throttling (sched_rt_runtime_us,
95 % of each second): past it every FIFO thread of a CPU stops for the rest of the second, up to 50 ms
("sched: RT throttling activated" in dmesg after 20,000-frame mocap bursts, the peer and the mocap client
both flat out), hence the shorter mocap burst in the tests (6,000 frames).  With all this the runs show receive gaps
under 20 ms at load 5 to 10; at higher loads (20 and more seen here) a flood test can still end in a
false stale fault.  It is the test's set-up, not a fix of the drivers.

Observation for the tests, recorded where the core reads: ``pose_reads`` / ``wrench_reads``, per
``read_pose`` / ``read_wrench`` call, ``(t_read, frame_number or ft_sequence, sample.t_s)``; with the
peers' send times (``PeerProcess.sent_times``) they give the age of the sample the core used, from when
the peer sent it (a client that served a backlog would show old samples with fresh receive stamps).
``truth`` is ``(sim time, y, yd)`` of the plant after the last step.
"""

from __future__ import annotations

import math
import mmap
import multiprocessing
import os
import random
import struct
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore.dynamics import pose_to_platform_wrench
from controlcore.interfaces import PoseSample, WrenchSample
from drivers.natnet import Y_UP_TO_F, NatNetClient, NatNetConfig
from drivers.netft import NetFTClient, NetFTConfig
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec
from tests.natnet_server import (
    FRAMEOFDATA,
    MALFORMED_KINDS,
    Body,
    SimNatNetServer,
    frame_payload,
    malformed_datagram,
    mocap_pose_from_platform,
    pack,
)
from tests.rdt_peer import RDTPeer, encode_record, wrench_to_counts

__all__ = [
    "FT_RATE_HZ",
    "MOCAP_RATE_HZ",
    "NetSimRobot",
    "PeerProcess",
    "Realtime",
    "RecordingRDTPeer",
    "TruthBoard",
    "ages_s",
]

Array = NDArray[np.float64]
MOCAP_RATE_HZ = 120.0
FT_RATE_HZ = 1000.0
# SCHED_FIFO priorities, where the OS allows them: the core's control thread has 50
# (controlcore.service.REALTIME_PRIORITY), its other threads CORE_THREADS_PRIORITY during a test (Realtime),
# the peers PEER_PRIORITY (see the module docstring).
CORE_THREADS_PRIORITY = 30
PEER_PRIORITY = 20
BURST_CHUNK = 256  # a burst goes out in runs of this many datagrams back to back ...
BURST_PAUSE_S = 0.0005  # ... with this pause between runs (see the module docstring)
_FT_SEQ = struct.Struct(">I")


# ------------------------------------------------------------------------------------------------------
# The plant's truth, shared with the peer process


class TruthBoard:
    """The plant's true pose y (4,) and the leg's wrench in {M} (6,), one writer, readers in any process.

    A seqlock on an mmap'd file: the writer makes the counter odd, writes, makes it even; a reader retries
    while it is odd or changed under it."""

    _LAYOUT = struct.Struct("<Q10d")

    def __init__(self, path: Path, create: bool = False) -> None:
        if create:
            Path(path).write_bytes(bytes(self._LAYOUT.size))
        self._file = open(path, "r+b")
        self._map = mmap.mmap(self._file.fileno(), self._LAYOUT.size)
        self._seq = 0

    def write(self, y: Sequence[float], wrench: Sequence[float]) -> None:
        self._seq += 1
        struct.pack_into("<Q", self._map, 0, 2 * self._seq - 1)
        struct.pack_into("<10d", self._map, 8, *y, *wrench)
        struct.pack_into("<Q", self._map, 0, 2 * self._seq)

    def read(self) -> tuple[int, tuple[float, ...], tuple[float, ...]]:
        """(version, y, wrench); version 0: nothing written yet."""
        while True:
            seq, *values = self._LAYOUT.unpack_from(self._map)
            if seq % 2 == 0 and struct.unpack_from("<Q", self._map)[0] == seq:
                return seq // 2, tuple(values[:4]), tuple(values[4:])

    def close(self) -> None:
        self._map.close()
        self._file.close()


# ------------------------------------------------------------------------------------------------------
# Peers (run in the peer process)


class RecordingRDTPeer(RDTPeer):
    """An ``RDTPeer`` that records when each record left (``sent_at``: ft_sequence -> time.monotonic()),
    takes its load from ``load_source`` before each record, can stop streaming (``mute``) and can flood:
    ``flood_factor`` records per period (the box's rate times the factor) or, once, ``burst(n)`` more back
    to back; one datagram each, sequence numbers counting on."""

    def __init__(self, load_source: Callable[[], Sequence[float] | None] | None = None, **kw: object) -> None:
        super().__init__(**kw)  # type: ignore[arg-type]
        self.load_source = load_source
        self.sent_at: dict[int, float] = {}
        self.last_sent_t = -math.inf
        self.flood_factor = 1
        self._burst = 0

    def mute(self) -> None:
        """Stop sending records from now on, start requests or not (garbage still goes out)."""
        self.drop(1 << 62)

    def burst(self, n: int) -> None:
        """Send n more records back to back at the next period."""
        with self._lock:
            self._burst += int(n)

    def _emit(self) -> None:
        with self._lock:
            n, self._burst = self._burst, 0
        for k in range(max(1, self.flood_factor) + n):
            load = self.load_source() if self.load_source is not None else None
            if load is not None:
                counts = wrench_to_counts(load, self.cpf, self.cpt)
                with self._lock:
                    self._load = counts
            super()._emit()
            if k % BURST_CHUNK == BURST_CHUNK - 1:
                time.sleep(BURST_PAUSE_S)

    def _sendto(self, data: bytes, count: bool = True) -> None:
        super()._sendto(data, count)
        if count:  # a record went out (garbage is sent with count=False): remember when
            t = time.monotonic()
            self.last_sent_t = t
            self.sent_at[_FT_SEQ.unpack_from(data, 4)[0]] = t


def natnet_garbage(body: Body, rng: random.Random) -> bytes:
    """One datagram the NatNet parser must reject (each kind raises NatNetError by construction)."""
    kind = rng.randrange(6)
    if kind == 0:  # the simulated server's broken frames (tests/test_natnet.py: each one raises)
        return malformed_datagram(MALFORMED_KINDS[rng.randrange(len(MALFORMED_KINDS))], (4, 1), [body])
    if kind == 1:  # random bytes whose header claims more payload than there is
        data = bytearray(rng.randbytes(rng.randrange(4, 600)))
        struct.pack_into("<H", data, 2, len(data) - 4 + 1 + rng.randrange(60_000))
        return bytes(data)
    if kind == 2:  # shorter than the header, or empty
        return rng.randbytes(rng.randrange(4))
    good = pack(FRAMEOFDATA, frame_payload((4, 1), 1, [body]))
    if kind == 3:  # a real frame cut anywhere, the header still saying its full length
        return good[: rng.randrange(4, len(good))]
    if kind == 4:  # a real frame with bytes after it
        return good + rng.randbytes(rng.randrange(1, 40))
    return pack(FRAMEOFDATA, frame_payload((3, 1), 1, [body]))  # a 3.1 frame on a 4.1 stream


def rdt_garbage(seq: int, rng: random.Random) -> tuple[bytes, bool]:
    """One datagram the RDT client must reject near the stream's sequence ``seq``, and whether it is
    malformed (else a well-formed record with an absurd sequence: RDT has no checksum, so a record is
    judged by its rdt_sequence only)."""
    kind = rng.randrange(5)
    if kind == 0:  # random bytes, never a whole number of records
        n = rng.randrange(0, 300)
        return rng.randbytes(n + (1 if n % 36 == 0 else 0)), True
    if kind == 1:  # a truncated record
        return encode_record(seq, 0, 0, (0,) * 6)[: rng.randrange(1, 36)], True
    if kind == 2:  # a record and a few stray bytes
        return encode_record(seq, 0, 0, (0,) * 6) + rng.randbytes(rng.randrange(1, 36)), True
    counts = (10**9,) * 6  # 1000 N on every axis, beyond the sensor's range, should one be taken as a sample
    if kind == 3:  # from far ahead: an implausible jump (stale)
        return encode_record(seq + 100_000 + rng.randrange(1000), 7, 0xDEAD, counts), False
    return encode_record(seq + (1 << 31) + rng.randrange(1000), 7, 0xDEAD, counts), False  # from the past


class _Garbage:
    """Garbage to one or both clients, ``rate_hz`` datagrams a second each, in a thread, until stopped."""

    def __init__(self, side: _PeerSide, pose: bool, wrench: bool, rate_hz: float, seed: int) -> None:
        self.side, self.pose, self.wrench, self.rate_hz = side, pose, wrench, rate_hz
        self.rng = random.Random(seed)
        self.counts = {"natnet": 0, "rdt_malformed": 0, "rdt_absurd": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="garbage", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        server, peer = self.side.server, self.side.peer
        assert server is not None and peer is not None
        t0, k = time.monotonic(), 0
        while not self._stop.is_set():
            if self.pose:
                server.send_datagram(natnet_garbage(self.side.body(), self.rng))
                self.counts["natnet"] += 1
            if self.wrench:
                data, malformed = rdt_garbage(peer._seq, self.rng)
                peer.send_garbage(data)
                self.counts["rdt_malformed" if malformed else "rdt_absurd"] += 1
            k += 1
            self._stop.wait(max(0.0, t0 + k / self.rate_hz - time.monotonic()))

    def stop(self) -> dict[str, int]:
        self._stop.set()
        self._thread.join(5.0)
        assert self.side.peer is not None
        deadline = time.monotonic() + 2.0
        while self.side.peer.garbage_pending and time.monotonic() < deadline:
            time.sleep(0.001)
        return self.counts


class _PeerSide:
    """The peer process's state: one NatNet server and one RDT box at a time, fed from the TruthBoard."""

    def __init__(self, board: TruthBoard) -> None:
        self.board = board
        self.server: SimNatNetServer | None = None
        self.peer: RecordingRDTPeer | None = None
        self.garbage: _Garbage | None = None
        self._body: tuple[int, Body | None] = (-1, None)
        self._lock = threading.Lock()

    def body(self) -> Body:
        """The platform's rigid body as Motive streams it for the plant's latest true pose."""
        version, y, _ = self.board.read()
        with self._lock:
            seen, body = self._body
            if version != seen or body is None:  # converted once per plant step, however fast we send
                pos, quat = mocap_pose_from_platform(y, Y_UP_TO_F)
                body = Body(1, pos, quat, params=1)
                self._body = (version, body)
            return body

    def _wrench(self) -> tuple[float, ...]:
        return self.board.read()[2]

    def stream_pose(self, rate_hz: float) -> None:
        assert self.server is not None
        self.server.stream(lambda k, t: [self.body()], rate_hz=rate_hz, duration_s=600.0)

    def handle(self, verb: str, *args: object) -> object:
        if verb == "open":
            self.close_peers()
            self.server = SimNatNetServer(version=(4, 1)).start()
            self.peer = RecordingRDTPeer(load_source=self._wrench, rate_hz=FT_RATE_HZ).start()
            self.stream_pose(MOCAP_RATE_HZ)
            return self.server.command_address[1], self.peer.port
        if verb == "close":
            self.close_peers()
            return None
        server, peer = self.server, self.peer
        assert server is not None and peer is not None, "no peers open"
        if verb == "stream_pose":
            self.stream_pose(float(args[0]))  # type: ignore[arg-type]
            return None
        if verb == "stop_pose":
            server.stop_stream()  # joins the stream thread: nothing more is sent
            return server.sent[-1].t_send
        if verb == "burst_pose":  # back to back, each frame the plant's current pose
            t0 = time.monotonic()
            for k in range(int(args[0])):  # type: ignore[call-overload]
                server.send_frame([self.body()])
                if k % BURST_CHUNK == BURST_CHUNK - 1:
                    time.sleep(BURST_PAUSE_S)
            return t0, time.monotonic()
        if verb == "mute_wrench":
            peer.mute()
            return None
        if verb == "flood_wrench":
            peer.flood_factor = int(args[0])  # type: ignore[call-overload]
            return None
        if verb == "burst_wrench":
            target = peer.records_sent + int(args[0])  # type: ignore[call-overload]
            t0 = time.monotonic()
            peer.burst(int(args[0]))  # type: ignore[call-overload]
            deadline = t0 + 30.0
            while peer.records_sent < target and time.monotonic() < deadline:
                time.sleep(0.001)
            return t0, time.monotonic()
        if verb == "garbage_start":
            pose, wrench, rate_hz, seed = args
            self.garbage = _Garbage(self, bool(pose), bool(wrench), float(rate_hz), int(seed))  # type: ignore[arg-type]
            return None
        if verb == "garbage_stop":
            assert self.garbage is not None
            counts, self.garbage = self.garbage.stop(), None
            return counts
        if verb == "sent_times":
            frames = {f.frame_number: f.t_send for f in list(server.sent)}
            return frames, dict(peer.sent_at), peer.last_sent_t
        raise ValueError(f"unknown peer command {verb!r}")

    def close_peers(self) -> None:
        if self.garbage is not None:
            self.garbage.stop()
            self.garbage = None
        if self.server is not None:
            self.server.stop()
            self.server = None
        if self.peer is not None:
            self.peer.close()
            self.peer = None


def _peer_main(conn: multiprocessing.connection.Connection, board_path: str) -> None:
    try:  # threads started from here inherit it
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PEER_PRIORITY))
        realtime = True
    except (AttributeError, OSError):
        realtime = False
    side = _PeerSide(TruthBoard(Path(board_path)))
    conn.send(("ready", realtime))
    try:
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                return
            if msg[0] == "exit":
                return
            try:
                conn.send(("ok", side.handle(*msg)))
            except Exception as exc:  # report to the test, keep serving
                conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        side.close_peers()


class PeerProcess:
    """The simulated NatNet server and Net F/T box in a process of their own (see the module docstring)."""

    def __init__(self, workdir: Path, timeout_s: float = 30.0) -> None:
        self.board = TruthBoard(workdir / "truth.bin", create=True)
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_peer_main, args=(child, str(workdir / "truth.bin")), daemon=True)
        self._proc.start()
        child.close()
        self._lock = threading.Lock()
        if not self._conn.poll(timeout_s):
            self.close()
            raise TimeoutError("the peer process did not start")
        kind, self.realtime = self._conn.recv()
        assert kind == "ready"

    def call(self, verb: str, *args: object, timeout_s: float = 30.0) -> object:
        with self._lock:
            self._conn.send((verb, *args))
            if not self._conn.poll(timeout_s):
                raise TimeoutError(f"the peer process did not answer {verb!r}")
            kind, value = self._conn.recv()
        if kind != "ok":
            raise RuntimeError(f"peer process: {verb}: {value}")
        return value

    def close(self) -> None:
        try:
            self._conn.send(("exit",))
        except OSError:
            pass
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)
        self._conn.close()
        self.board.close()


# ------------------------------------------------------------------------------------------------------
# The hybrid robot (in the core's process)


class NetSimRobot:
    """SimRobot's plant, actuators and encoders; pose and wrench from the network drivers (module docstring).

    ``connect`` opens fresh peers in ``peers``, waits (at most ``timeout_s``) for a valid pose and wrench
    and tares the sensor, as a therapist does with the leg strapped in and at rest."""

    def __init__(self, peers: PeerProcess, y0: ArrayLike, patient: PatientSpec | None = None, seed: int = 0) -> None:
        self.peers = peers
        self.sim = SimRobot(y0, patient or PatientSpec(), seed=seed)
        self.mocap: NatNetClient | None = None
        self.ft: NetFTClient | None = None
        self.pose_reads: list[tuple[float, int, float]] = []
        self.wrench_reads: list[tuple[float, int, float]] = []
        self._publish()

    # -- lifecycle -----------------------------------------------------------------------------------

    def connect(self, timeout_s: float = 10.0) -> NetSimRobot:
        command_port, rdt_port = self.peers.call("open")  # type: ignore[misc]
        self.mocap = NatNetClient(
            NatNetConfig(
                server_address="127.0.0.1",
                local_address="127.0.0.1",
                command_port=command_port,
                data_port=0,
                use_multicast=False,
                rigid_body_id=1,
                keepalive_period_s=0.1,
                connect_retry_s=0.1,
            )
        ).connect()
        self.ft = NetFTClient(NetFTConfig("127.0.0.1", port=rdt_port)).connect()
        deadline = time.monotonic() + timeout_s
        while not (self.mocap.read_pose().valid and np.isfinite(self.ft.read_wrench().wrench).all()):
            if time.monotonic() > deadline:
                raise TimeoutError(f"no pose or wrench: {self.mocap.stats()} {self.ft.stats}")
            time.sleep(0.005)
        self.ft.tare()
        return self

    def close(self) -> None:
        for part in (self.mocap, self.ft):
            if part is not None:
                part.close()
        self.peers.call("close")

    def __enter__(self) -> NetSimRobot:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- faults, made by the peers -------------------------------------------------------------------

    def stream_pose(self, rate_hz: float) -> None:
        """(Re)start the mocap stream at ``rate_hz``; frame numbers keep counting up."""
        self.peers.call("stream_pose", rate_hz)

    def stop_pose(self) -> float:
        """Stop the mocap stream; returns when its last frame was sent."""
        return self.peers.call("stop_pose")  # type: ignore[return-value]

    def burst_pose(self, n: int) -> tuple[float, float]:
        """n more frames back to back (besides the stream); returns when the burst began and ended."""
        return self.peers.call("burst_pose", n)  # type: ignore[return-value]

    def mute_wrench(self) -> None:
        self.peers.call("mute_wrench")

    def flood_wrench(self, factor: int) -> None:
        self.peers.call("flood_wrench", factor)

    def burst_wrench(self, n: int) -> tuple[float, float]:
        return self.peers.call("burst_wrench", n)  # type: ignore[return-value]

    def garbage_start(self, pose: bool, wrench: bool, rate_hz: float, seed: int = 7) -> None:
        self.peers.call("garbage_start", pose, wrench, rate_hz, seed)

    def garbage_stop(self) -> dict[str, int]:
        return self.peers.call("garbage_stop")  # type: ignore[return-value]

    def sent_times(self) -> tuple[dict[int, float], dict[int, float], float]:
        """(frame number -> send time, ft_sequence -> send time, last record's send time)."""
        return self.peers.call("sent_times")  # type: ignore[return-value]

    # -- the simulated world (control thread) --------------------------------------------------------

    def _publish(self) -> None:
        y, yd = self.sim.ground_truth()
        wrench = pose_to_platform_wrench(self.sim.patient_force(), y)
        self.truth = (self.sim.time_s, tuple(y.tolist()), tuple(yd.tolist()))
        self.peers.board.write(self.truth[1], wrench.tolist())

    def advance(self, dt_s: float) -> None:
        self.sim.advance(dt_s)
        self._publish()

    # -- Robot -----------------------------------------------------------------------------------------

    def read_pose(self) -> PoseSample:
        assert self.mocap is not None
        sample, diag = self.mocap.latest()
        self.pose_reads.append((time.monotonic(), -1 if diag is None else diag.frame_number, sample.t_s))
        return sample

    def read_wrench(self) -> WrenchSample:
        assert self.ft is not None
        sample, record = self.ft._latest  # one reference: the sample and the record behind it, never torn
        self.wrench_reads.append((time.monotonic(), -1 if record is None else record.ft_sequence, sample.t_s))
        return sample

    def tare(self) -> None:
        assert self.ft is not None
        self.ft.tare()

    def read_positions(self) -> Array:
        return self.sim.read_positions()

    def command_force(self, tau_n: Array) -> Array:
        return self.sim.command_force(tau_n)

    def command_position(self, q_m: Array) -> Array:
        return self.sim.command_position(q_m)

    def enable(self) -> None:
        self.sim.enable()

    def brake(self) -> None:
        self.sim.brake()

    def fault(self) -> str | None:
        return (self.ft.fault() if self.ft is not None else None) or self.sim.fault()

    @property
    def braked(self) -> bool:
        return self.sim._plant.braked


def ages_s(reads: Sequence[tuple[float, int, float]], sent_at: dict[int, float], since: float, until: float) -> Array:
    """Age [s] of each sample read in [since, until): read time minus the time its peer sent it."""
    return np.array([t - sent_at[n] for t, n, _ in reads if since <= t < until and n in sent_at])


class Realtime:
    """Every thread of this process at SCHED_FIFO ``priority`` while inside (threads started meanwhile
    inherit it; one already at a higher FIFO priority, the core's control thread, keeps its own), then
    back to SCHED_OTHER; ``granted`` says whether the OS allowed it (see ``NetSimRobot``'s docstring)."""

    def __init__(self, priority: int = CORE_THREADS_PRIORITY) -> None:
        self.priority = priority
        self.granted = False

    def __enter__(self) -> Realtime:
        for tid in _threads():
            try:
                fifo = os.sched_getscheduler(tid) == os.SCHED_FIFO
                if fifo and os.sched_getparam(tid).sched_priority >= self.priority:
                    continue
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(self.priority))
                self.granted = True
            except OSError:  # not permitted, or the thread just ended
                pass
        return self

    def __exit__(self, *exc: object) -> None:
        for tid in _threads():
            try:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass

    def receivers(self, robot: NetSimRobot) -> None:
        """The clients' receiver threads just above the core's other threads, rate-monotonic (the F/T at
        1 kHz above the mocap at 120 Hz): a receiver busy with a flood then cannot keep the other off the
        CPU, as it cannot under the normal scheduler of a real core, where threads share the CPU."""
        if not self.granted:
            return
        for client, above in ((robot.ft, 2), (robot.mocap, 1)):
            thread = getattr(client, "_thread", None)
            if thread is not None and thread.native_id is not None:
                os.sched_setscheduler(thread.native_id, os.SCHED_FIFO, os.sched_param(self.priority + above))


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # not Linux
        return []
