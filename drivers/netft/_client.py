"""Net F/T live client: ``NetFTConfig``, ``NetFTStats`` and ``NetFTClient`` (a ``WrenchSource``).

One connected UDP socket and one receiver thread; stream restarts, the tare sequence and the threading
rules are described in the ``drivers.netft`` docstring.
"""

from __future__ import annotations

import math
import queue
import select
import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from controlcore.dynamics import platform_wrench_to_pose
from controlcore.interfaces import WrenchSample
from drivers.netft._wire import (
    _HALF,
    DEFAULT_COUNTS_PER_UNIT,
    RDT_PORT,
    SEQUENCE_MODULUS,
    Array,
    NetFTError,
    NetFTTimeoutError,
    RDTCommand,
    RDTRecord,
    RDTStream,
    SequenceTracker,
    _check_cp,
    build_request,
    mounting_matrix,
)

_MAX_DATAGRAM = 65536
_DRAIN_LIMIT = 100_000
_BATCH_LIMIT = 1024  # datagrams taken in after one, before the newest is converted (~10 ms of reading)


# 4. Live client -------------------------------------------------------------------------------------

_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
_STREAMING = {"realtime": RDTCommand.START_REALTIME, "buffered": RDTCommand.START_BUFFERED}


@dataclass(frozen=True)
class NetFTConfig:
    """Settings of one Net F/T box; validated at construction, each error names its field.

    Parameters
    ----------
    address : str
        IP address or host name of the box.
    port : int
        RDT UDP port (1 .. 65535); 49152 unless changed on the box's Communication page.
    cpf, cpt : float
        Counts per N and per N·m: ``cfgcpf`` and ``cfgcpt`` of ``http://<box>/netftapi2.xml`` (with
        ``scfgfu`` = N, ``scfgtu`` = N·m).  The 1e6 defaults are the fakes' value, not the device's.
    rotation : 3x3 nested tuples of float
        The sensor axes in {M} (``v_M = R v_S``), a proper rotation (orthonormal to 1e-6, det +1).
    position_m : (float, float, float)
        The sensor origin in {M} [m], each coordinate within +-1 m (catches millimetres).
    resend_timeout_s : float
        Resend the start request when no record was accepted for this long [s] (0.001 .. 10).
    streaming : str
        ``"realtime"`` (0x0002, the NetBox default) or ``"buffered"`` (0x0003).
    host_zero : bool
        ``tare()`` also zeroes on the host from the mean of the first records after the bias.
    tare_samples : int
        Records averaged by the host zero (1 .. 100000); 100 = 0.1 s at 1 kHz, as the simulator does.
    tare_timeout_s : float
        How long ``tare()`` waits for its records [s] (> 0).
    restart_window : int
        Largest rdt_sequence taken as the first record of a new stream (1 .. 2**32 - 1) [records].
    max_gap : int
        Largest accepted rdt_sequence step (1 .. 2**31 - 1) [records].
    receive_buffer_bytes : int
        Requested SO_RCVBUF [bytes] (the kernel may cap it; >= 4096).
    """

    address: str
    port: int = RDT_PORT
    cpf: float = DEFAULT_COUNTS_PER_UNIT
    cpt: float = DEFAULT_COUNTS_PER_UNIT
    rotation: tuple[tuple[float, float, float], ...] = _IDENTITY
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    resend_timeout_s: float = 0.1
    streaming: str = "realtime"
    host_zero: bool = True
    tare_samples: int = 100
    tare_timeout_s: float = 1.0
    restart_window: int = 2048
    max_gap: int = 65536
    receive_buffer_bytes: int = 1 << 20

    def __post_init__(self) -> None:
        if not isinstance(self.address, str) or not self.address:
            raise ValueError("address must be a non-empty host name or IP address")
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 1 <= self.port <= 65535:
            raise ValueError(f"port must be an integer in 1 .. 65535, got {self.port!r}")
        object.__setattr__(self, "cpf", _check_cp("cpf", self.cpf))
        object.__setattr__(self, "cpt", _check_cp("cpt", self.cpt))
        try:
            r = np.asarray(self.rotation, dtype=float)
            p = np.asarray(self.position_m, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"rotation and position_m must be numeric: {exc}") from exc
        if r.shape != (3, 3) or not np.all(np.isfinite(r)):
            raise ValueError(f"rotation must be a finite 3x3 matrix, got shape {r.shape}")
        if np.abs(r @ r.T - np.eye(3)).max() > 1e-6 or np.linalg.det(r) < 0.0:
            raise ValueError("rotation must be a proper rotation matrix (orthonormal to 1e-6, det +1)")
        if p.shape != (3,) or not np.all(np.isfinite(p)) or np.abs(p).max() > 1.0:
            raise ValueError(f"position_m must be 3 finite coordinates within +-1 m, got {self.position_m!r}")
        object.__setattr__(self, "rotation", tuple(tuple(float(v) for v in row) for row in r))
        object.__setattr__(self, "position_m", tuple(float(v) for v in p))
        _check_range("resend_timeout_s", self.resend_timeout_s, 0.001, 10.0)
        _check_range("tare_timeout_s", self.tare_timeout_s, 1e-6, 3600.0)
        if self.streaming not in _STREAMING:
            raise ValueError(f"streaming must be one of {sorted(_STREAMING)}, got {self.streaming!r}")
        if not isinstance(self.host_zero, bool):
            raise ValueError(f"host_zero must be a bool, got {self.host_zero!r}")
        _check_int("tare_samples", self.tare_samples, 1, 100_000)
        _check_int("restart_window", self.restart_window, 1, SEQUENCE_MODULUS - 1)
        _check_int("max_gap", self.max_gap, 1, _HALF - 1)
        _check_int("receive_buffer_bytes", self.receive_buffer_bytes, 4096, 1 << 30)

    @property
    def start_command(self) -> RDTCommand:
        """The start request for ``streaming``."""
        return _STREAMING[self.streaming]


def _check_range(name: str, value: float, lo: float, hi: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (lo <= value <= hi):
        raise ValueError(f"{name} must be a number in {lo} .. {hi} s, got {value!r}")


def _check_int(name: str, value: int, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in {lo} .. {hi}, got {value!r}")


@dataclass(frozen=True)
class NetFTStats:
    """Counters since ``connect()`` [counts of datagrams, records or requests]."""

    datagrams: int  # datagrams received, well-formed or not
    received: int  # well-formed records received
    accepted: int  # records taken as newest
    lost: int  # sequence gaps
    duplicates: int  # dropped: same rdt_sequence as the last accepted
    reordered: int  # dropped: older than the last accepted
    stale: int  # dropped: from a superseded stream, or an implausible jump
    malformed: int  # datagrams not a positive multiple of 36 bytes
    status_latched: int  # OR of every non-zero status of accepted records
    last_status: int
    start_requests: int
    bias_requests: int
    socket_errors: int

    @property
    def out_of_order(self) -> int:
        """Records dropped as duplicate or reordered."""
        return self.duplicates + self.reordered


@dataclass
class _TareJob:
    needed: int
    done: threading.Event = field(default_factory=threading.Event)
    error: str | None = None
    total: Array = field(default_factory=lambda: np.zeros(6))
    n: int = 0
    linked: list[_TareJob] = field(default_factory=list)

    def finish(self, error: str | None = None) -> None:
        self.error = error
        self.done.set()
        for job in self.linked:  # superseded tares end with this one
            job.finish(error)


_NO_SAMPLE = WrenchSample(-math.inf, np.full(6, math.nan))
_NO_SAMPLE.wrench.setflags(write=False)


class NetFTClient:
    """A Net F/T box as a ``WrenchSource``: the latest wrench in {M} about Om, never blocking.

    Parameters
    ----------
    config : NetFTConfig

    Examples
    --------
    >>> with NetFTClient(NetFTConfig("192.168.1.1", cpf=1e6, cpt=1e6)) as ft:  # doctest: +SKIP
    ...     ft.tare()
    ...     sample = ft.read_wrench()
    """

    def __init__(self, config: NetFTConfig) -> None:
        self.config = config
        self._x = mounting_matrix(config.rotation, config.position_m)
        self._scale = np.repeat([1.0 / config.cpf, 1.0 / config.cpt], 3)
        self._poll_s = min(0.01, config.resend_timeout_s / 4.0)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._reset_state()

    def _reset_state(self) -> None:
        c = self.config
        self._stream = RDTStream(SequenceTracker(c.restart_window, c.max_gap))
        self._latest: tuple[WrenchSample, RDTRecord | None] = (_NO_SAMPLE, None)
        self._offset = np.zeros(6)
        self._requests: queue.SimpleQueue[tuple[str, _TareJob]] = queue.SimpleQueue()
        self._tare: _TareJob | None = None
        self._last_accept_t = -math.inf
        self._last_start_t = -math.inf
        self._start_requests = 0
        self._bias_requests = 0
        self._socket_errors = 0
        self._thread_error: BaseException | None = None

    # lifecycle --------------------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        """Whether the socket is open and the receiver thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def connect(self) -> NetFTClient:
        """Open the socket, start the receiver thread and request streaming; no-op if connected.

        Returns without waiting for data: ``read_wrench`` returns NaN with ``t_s = -inf`` until the
        first record arrives.

        Raises
        ------
        NetFTError
            If the address does not resolve or the socket cannot be set up.
        """
        if self._thread is not None:
            return self
        c = self.config
        try:
            family, kind, proto, _, sockaddr = socket.getaddrinfo(c.address, c.port, type=socket.SOCK_DGRAM)[0]
            sock = socket.socket(family, kind, proto)
        except OSError as exc:
            raise NetFTError(f"netft: cannot open a UDP socket to {c.address}:{c.port}: {exc}") from exc
        try:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, c.receive_buffer_bytes)
            except OSError:
                pass  # the kernel's default buffer still works
            sock.connect(sockaddr)  # the box answers from its RDT port; this filters everything else
            sock.settimeout(self._poll_s)
        except OSError as exc:
            sock.close()
            raise NetFTError(f"netft: cannot connect a UDP socket to {c.address}:{c.port}: {exc}") from exc
        self._reset_state()
        self._sock = sock
        self._stop.clear()
        now = time.monotonic()
        self._last_accept_t = now
        self._send_start(now)
        self._thread = threading.Thread(target=self._run, name=f"netft-rdt-{c.address}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the receiver, send the stop request (best effort) and close the socket; idempotent."""
        thread, sock = self._thread, self._sock
        self._thread = None
        if thread is not None:
            self._stop.set()
            thread.join(timeout=5.0)
        if sock is not None:
            self._send(RDTCommand.STOP)
            sock.close()
            self._sock = None
        pending = [self._tare] if self._tare is not None else []
        self._tare = None
        while True:
            try:
                pending.append(self._requests.get_nowait()[1])
            except queue.Empty:
                break
        for job in pending:
            job.finish("netft: closed during tare")

    def __enter__(self) -> NetFTClient:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # WrenchSource -----------------------------------------------------------------------------------

    def read_wrench(self) -> WrenchSample:
        """The latest sample: ``t_s`` = ``time.monotonic()`` at reception [s], wrench in {M} about Om.

        The wrench is (Fx, Fy, Fz [N], Mx, My, Mz [N·m]), a read-only array.  Before the first record
        the wrench is NaN and ``t_s`` is ``-inf``.  Never blocks and takes no lock.
        """
        return self._latest[0]

    def tare(self, wait: bool = True) -> None:
        """Zero the sensor on the current load: device bias 0x0042, restart, then the host zero.

        See the ``drivers.netft`` docstring for the sequence.  A tare supersedes a pending one.

        Parameters
        ----------
        wait : bool
            Block until done (default) or return at once (then poll ``tare_pending``).

        Raises
        ------
        NetFTError
            If not connected, or closed during the tare.
        NetFTTimeoutError
            If the records were not in within ``tare_timeout_s``; the tare is then cancelled and the
            host offset stays zero (the device bias may or may not have been applied).
        """
        if not self.connected:
            raise NetFTError("netft: tare() needs a connected client")
        job = _TareJob(needed=self.config.tare_samples if self.config.host_zero else 1)
        self._requests.put(("tare", job))
        if not wait:
            return
        if not job.done.wait(self.config.tare_timeout_s):
            self._requests.put(("cancel", job))
            raise NetFTTimeoutError(
                f"netft: tare: {job.needed} records after the bias not received within {self.config.tare_timeout_s} s"
            )
        if job.error is not None:
            raise NetFTError(job.error)

    # extras -----------------------------------------------------------------------------------------

    @property
    def tare_pending(self) -> bool:
        """Whether a tare was requested and has not finished."""
        return self._tare is not None or not self._requests.empty()

    def read_pose_wrench(self, y: ArrayLike) -> tuple[float, Array]:
        """``(t_s, W)``: the latest wrench as generalized force W (4,) at pose y [N, N, N·m, N·m].

        ``W = controlcore.dynamics.platform_wrench_to_pose(wrench_M, y)``; NaN before the first record.
        """
        sample = self._latest[0]
        return sample.t_s, platform_wrench_to_pose(sample.wrench, y)

    @property
    def last_record(self) -> RDTRecord | None:
        """The record behind the latest sample (None before the first)."""
        return self._latest[1]

    @property
    def stats(self) -> NetFTStats:
        """A snapshot of the counters (fields read without a lock, each one current)."""
        s, t = self._stream, self._stream.tracker
        return NetFTStats(
            datagrams=s.datagrams,
            received=s.records,
            accepted=t.accepted,
            lost=t.lost,
            duplicates=t.duplicates,
            reordered=t.reordered,
            stale=t.stale,
            malformed=s.malformed,
            status_latched=s.status_latched,
            last_status=s.last_status,
            start_requests=self._start_requests,
            bias_requests=self._bias_requests,
            socket_errors=self._socket_errors,
        )

    def clear_status_latch(self) -> None:
        """Forget latched status bits (host side; the box's own threshold latch is untouched)."""
        self._stream.status_latched = 0

    def fault(self) -> str | None:
        """A fault naming the driver: a dead receiver thread or a latched non-zero status; else None."""
        if self._thread_error is not None:
            return f"netft: receiver thread failed: {self._thread_error!r}"
        if self._stream.status_latched:
            return f"netft: sensor status 0x{self._stream.status_latched:08X} latched"
        return None

    # receiver thread --------------------------------------------------------------------------------

    def _send(self, command: int) -> None:
        sock = self._sock
        if sock is None:
            return
        try:
            sock.send(build_request(command))
        except OSError:
            self._socket_errors += 1

    def _send_start(self, now: float) -> None:
        self._stream.restart()
        self._send(self.config.start_command)
        self._start_requests += 1
        self._last_start_t = now

    def _run(self) -> None:
        sock = self._sock
        assert sock is not None
        timeout = self.config.resend_timeout_s
        try:
            while not self._stop.is_set():
                try:
                    records = self._stream.feed(sock.recv(_MAX_DATAGRAM))
                    # Then what else waits (a flood): parse and sequence each, convert only the newest.  Each
                    # conversion costs more than a burst leaves between datagrams, so converting them all would
                    # serve the socket buffer's backlog (88 ms old measured) under fresh receive times.
                    sock.setblocking(False)
                    try:
                        for _ in range(_BATCH_LIMIT):
                            records += self._stream.feed(sock.recv(_MAX_DATAGRAM))
                    except (BlockingIOError, InterruptedError):
                        pass
                    except OSError:
                        self._socket_errors += 1
                    finally:
                        sock.settimeout(self._poll_s)
                    self._on_records(records, time.monotonic())
                except TimeoutError:
                    pass
                except OSError:
                    if self._stop.is_set():
                        break
                    self._socket_errors += 1  # e.g. ICMP port unreachable: no box (yet)
                    self._stop.wait(self._poll_s)
                now = time.monotonic()
                self._service_requests(sock, now)
                if now - max(self._last_accept_t, self._last_start_t) >= timeout:
                    self._send_start(now)
        except Exception as exc:  # a bug must not kill the thread silently: fault() reports it
            self._thread_error = exc

    def _on_datagram(self, data: bytes, now: float) -> None:
        self._on_records(self._stream.feed(data), now)

    def _on_records(self, records: list[RDTRecord], now: float) -> None:
        if not records:
            return
        self._last_accept_t = now
        job = self._tare
        if job is not None:
            for rec in records:
                job.total += np.asarray(rec[3], dtype=float) * self._scale
                job.n += 1
                if job.n >= job.needed:
                    break
            if job.n < job.needed:
                return  # no sample published during a tare
            self._offset = job.total / job.n if self.config.host_zero else np.zeros(6)
            self._tare = None
            job.finish()
        rec = records[-1]
        wrench = self._x @ (np.asarray(rec[3], dtype=float) * self._scale - self._offset)
        wrench.setflags(write=False)
        self._latest = (WrenchSample(now, wrench), rec)

    def _service_requests(self, sock: socket.socket, now: float) -> None:
        while True:
            try:
                kind, job = self._requests.get_nowait()
            except queue.Empty:
                return
            if kind == "cancel":
                if self._tare is job:
                    self._tare = None
                continue
            # Queued datagrams belong to the old zero: process them before the bias.
            for _ in range(_DRAIN_LIMIT):
                if not select.select([sock], [], [], 0.0)[0]:
                    break
                try:
                    self._on_datagram(sock.recv(_MAX_DATAGRAM), time.monotonic())
                except OSError:
                    self._socket_errors += 1
                    break
            if self._tare is not None:
                job.linked.append(self._tare)
            self._offset = np.zeros(6)
            self._tare = job
            self._send(RDTCommand.SET_SOFTWARE_BIAS)
            self._bias_requests += 1
            self._send_start(time.monotonic())
