"""The 6-axis force/torque sensor over ATI Net F/T RDT (the robot's Schunk FTN-Delta on a NetBox).

Wire protocol (shared/spec/protocols.md sec. 2): UDP, port 49152, everything big-endian.

* Request, 8 bytes: ``u16 0x1234, u16 command, u32 sample_count`` (0 = until stopped); see ``RDTCommand``.
* Record, 36 bytes: ``u32 rdt_sequence, u32 ft_sequence, u32 status, i32 Fx Fy Fz Tx Ty Tz`` [counts];
  a datagram holds N records (N = 1 in real-time mode, the "RDT buffer size" in buffered mode).
* F [N] = counts / cpf and T [N·m] = counts / cpt.  The real cpf and cpt come from the box:
  ``http://<box>/netftapi2.xml``, tags ``cfgcpf`` and ``cfgcpt`` (units ``scfgfu``/``scfgtu`` must be N
  and N·m).  The defaults of 1e6 are what fakes and the ROS driver use; set the device's values in
  ``NetFTConfig``.
* rdt_sequence restarts at 1 for each request; a record whose sequence difference (mod 2**32) to the
  last accepted one is < 1 is dropped, gaps count as losses.  Status 0 is OK; non-zero is latched.

Layers, from pure to live:

1. ``build_request``, ``parse_records``, ``pack_records``, ``counts_to_wrench``: bytes <-> values.
2. ``SequenceTracker`` and ``RDTStream``: ordering, loss counting and the status latch, no I/O, no clock.
3. ``mounting_matrix`` and ``sensor_to_platform_wrench``: the sensor frame {S} -> the platform frame {M}
   with moments about Om (kinematics.md sec. 2.2 and 6).
4. ``NetFTConfig`` and ``NetFTClient``: one connected UDP socket and one receiver thread; the client
   implements ``controlcore.interfaces.WrenchSource``.

Stream restarts.  Every start request restarts rdt_sequence at 1, and the client sends one at connect,
whenever no record was accepted for ``resend_timeout_s`` (UDP may lose the request), and after a bias.
Records of the superseded stream can still be in flight, so after a restart the tracker accepts, as the
first record of the new stream, only a sequence in ``1..restart_window`` that does not continue the old
stream within ``STRAGGLER_WINDOW`` records; everything else counts as ``stale``.  Jumps larger than
``max_gap`` (a garbage datagram that happens to be 36 bytes long) are stale too; a genuinely lost stream
is recovered by the resend, which restarts it.

Tare decision.  ``tare()`` does both, in this order, on the receiver thread: (1) it processes the
datagrams already queued, (2) clears the host offset, sends the device bias 0x0042 and then a new start
request, so that every record of the new stream was sampled after the box handled the bias (the
newest command wins: a box that stops streaming on a bias is restarted too), and (3) with ``host_zero``
(default on) takes the mean of the first ``tare_samples`` records of the new stream as a host-side
offset.  The device bias keeps the counts small; the host zero makes the result right even if the bias
datagram was lost (UDP gives no acknowledgement) and removes the bias sample's noise.  While a tare runs,
no new sample is published: ``read_wrench`` returns the last pre-tare sample with its old ``t_s``, so a
staleness watchdog sees the pause.  ``tare()`` blocks (about ``tare_samples`` / rate, 0.1 s at 1 kHz)
unless called with ``wait=False``; call it at rest, before a session, not inside the control tick.

Threading.  The receiver thread owns the socket reads and all stream state.  ``read_wrench`` reads one
reference to an immutable sample: it takes no lock and never blocks.  Samples are latest-value: only
the newest accepted record of each datagram is converted.
"""

from __future__ import annotations

import math
import queue
import select
import socket
import struct
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore.dynamics import platform_wrench_to_pose
from controlcore.interfaces import WrenchSample

__all__ = [
    "DEFAULT_COUNTS_PER_UNIT",
    "RDT_HEADER",
    "RDT_PORT",
    "RECORD_SIZE",
    "REQUEST_SIZE",
    "SEQUENCE_MODULUS",
    "NetFTClient",
    "NetFTConfig",
    "NetFTError",
    "NetFTStats",
    "NetFTTimeoutError",
    "RDTCommand",
    "RDTError",
    "RDTRecord",
    "RDTStream",
    "SequenceTracker",
    "build_request",
    "counts_to_wrench",
    "mounting_matrix",
    "pack_records",
    "parse_records",
    "sensor_to_platform_wrench",
]

Array = NDArray[np.float64]

RDT_PORT = 49152
RDT_HEADER = 0x1234
REQUEST_SIZE = 8
RECORD_SIZE = 36
SEQUENCE_MODULUS = 1 << 32
DEFAULT_COUNTS_PER_UNIT = 1_000_000.0
STRAGGLER_WINDOW = 16  # records of a superseded stream still expected after a restart

_HALF = SEQUENCE_MODULUS >> 1
_REQUEST = struct.Struct(">HHI")
_RECORD = struct.Struct(">3I6i")
_MAX_DATAGRAM = 65536
_DRAIN_LIMIT = 100_000


class RDTCommand(IntEnum):
    """RDT request commands (Net F/T manual table 10.1)."""

    STOP = 0x0000
    START_REALTIME = 0x0002  # one record per datagram
    START_BUFFERED = 0x0003  # "RDT buffer size" records per datagram
    START_MULTI_UNIT = 0x0004
    RESET_THRESHOLD_LATCH = 0x0041
    SET_SOFTWARE_BIAS = 0x0042


class NetFTError(Exception):
    """A Net F/T driver failure (not connected, socket setup, tare superseded by close)."""


class RDTError(NetFTError, ValueError):
    """A malformed RDT datagram or record."""


class NetFTTimeoutError(NetFTError, TimeoutError):
    """The box did not deliver what was waited for in time."""


class RDTRecord(NamedTuple):
    """One RDT record; ``counts`` = (Fx, Fy, Fz, Tx, Ty, Tz) [counts]."""

    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, ...]


# 1. Wire format -------------------------------------------------------------------------------------


def build_request(command: int, sample_count: int = 0) -> bytes:
    """The 8-byte RDT request ``0x1234, command, sample_count``, big-endian.

    Parameters
    ----------
    command : int
        An ``RDTCommand`` or any u16.
    sample_count : int
        Records to send, 0 = until stopped (u32).

    Raises
    ------
    ValueError
        If ``command`` is not a u16 or ``sample_count`` not a u32.
    """
    if not 0 <= int(command) <= 0xFFFF:
        raise ValueError(f"command must be a u16, got {command!r}")
    if not 0 <= int(sample_count) < SEQUENCE_MODULUS:
        raise ValueError(f"sample_count must be a u32, got {sample_count!r}")
    return _REQUEST.pack(RDT_HEADER, int(command), int(sample_count))


def parse_records(data: bytes | bytearray | memoryview) -> list[RDTRecord]:
    """Decode a datagram of N x 36-byte records.

    Raises
    ------
    RDTError
        If the datagram is empty or its length is not a multiple of 36 bytes.
    """
    n = len(data)
    if n == 0 or n % RECORD_SIZE:
        raise RDTError(f"an RDT datagram is a positive multiple of {RECORD_SIZE} bytes, got {n}")
    return [RDTRecord(a, b, c, tuple(rest)) for a, b, c, *rest in _RECORD.iter_unpack(data)]


def pack_records(records: Iterable[RDTRecord | Sequence]) -> bytes:
    """Encode records (``(rdt_sequence, ft_sequence, status, counts)``) as one datagram.

    Raises
    ------
    ValueError
        If a field is out of its u32/i32 range or counts is not 6 values.
    """
    out = bytearray()
    for rec in records:
        seq, ft, status, counts = rec
        if len(counts) != 6:
            raise ValueError(f"a record has 6 counts, got {len(counts)}")
        try:
            out += _RECORD.pack(seq, ft, status, *counts)
        except struct.error as exc:
            raise ValueError(f"record field out of range: {exc}") from exc
    return bytes(out)


def _check_cp(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a positive finite number of counts per unit, got {value!r}")
    return v


def counts_to_wrench(
    counts: ArrayLike, cpf: float = DEFAULT_COUNTS_PER_UNIT, cpt: float = DEFAULT_COUNTS_PER_UNIT
) -> Array:
    """Counts (Fx..Tz) -> (Fx, Fy, Fz [N], Tx, Ty, Tz [N·m]) in the sensor frame.

    Parameters
    ----------
    counts : array_like, shape (6,)
    cpf, cpt : float
        Counts per N and per N·m (``cfgcpf``, ``cfgcpt`` of netftapi2.xml).
    """
    c = np.asarray(counts, dtype=float)
    if c.shape != (6,):
        raise ValueError(f"counts must have shape (6,), got {c.shape}")
    scale = np.repeat([1.0 / _check_cp("cpf", cpf), 1.0 / _check_cp("cpt", cpt)], 3)
    return c * scale


# 2. Ordering and status -----------------------------------------------------------------------------


class SequenceTracker:
    """Accept only records newer than the last accepted one, on rdt_sequence modulo 2**32.

    The difference ``d = (seq - last) mod 2**32`` read as a signed 32-bit number decides: ``d < 1`` is a
    duplicate (``d == 0``) or a reordered older record (``d < 0``) and is dropped; ``1 <= d <= max_gap``
    is accepted and ``d - 1`` records count as lost; ``d > max_gap`` is an implausible jump (stale).
    After ``restart()`` (a start request was sent) the next record opens a new stream: see the module
    docstring.  Until the new stream catches up with the old one, a record continuing the old stream
    (within ``STRAGGLER_WINDOW``) that does not continue the new one is stale.  A new tracker is in the
    restarted state.

    Parameters
    ----------
    restart_window : int
        Largest rdt_sequence accepted as the first record of a new stream (1 .. 2**32 - 1).
    max_gap : int
        Largest accepted sequence step (1 .. 2**31 - 1) [records].
    """

    def __init__(self, restart_window: int = 2048, max_gap: int = 65536) -> None:
        if not 1 <= restart_window < SEQUENCE_MODULUS:
            raise ValueError(f"restart_window must be in 1 .. 2**32 - 1, got {restart_window}")
        if not 1 <= max_gap < _HALF:
            raise ValueError(f"max_gap must be in 1 .. 2**31 - 1, got {max_gap}")
        self.restart_window = int(restart_window)
        self.max_gap = int(max_gap)
        self.last: int | None = None
        self.accepted = 0
        self.lost = 0
        self.duplicates = 0
        self.reordered = 0
        self.stale = 0
        self.restarting = True
        self._previous: int | None = None

    @property
    def out_of_order(self) -> int:
        """Duplicates plus reordered records, all dropped."""
        return self.duplicates + self.reordered

    def restart(self) -> None:
        """A start request was sent: the next accepted record begins a stream at rdt_sequence 1."""
        self.restarting = True
        self._previous = self.last

    def accept(self, seq: int) -> bool:
        """Whether the record with rdt_sequence ``seq`` is newer than everything accepted so far."""
        seq = int(seq) % SEQUENCE_MODULUS
        if self.restarting:
            prev = self._previous
            if (prev is not None and (seq - prev) % SEQUENCE_MODULUS <= STRAGGLER_WINDOW) or not (
                1 <= seq <= self.restart_window
            ):
                self.stale += 1
                return False
            self.restarting = False
            if seq - 1 <= self.max_gap:  # a stream begins at 1; one that does not has no known history
                self.lost += seq - 1
        else:
            assert self.last is not None
            d = (seq - self.last) % SEQUENCE_MODULUS
            if d == 0:
                self.duplicates += 1
                return False
            if d >= _HALF:
                self.reordered += 1
                return False
            prev = self._previous
            if d > self.max_gap or (
                prev is not None and d > STRAGGLER_WINDOW and (seq - prev) % SEQUENCE_MODULUS <= STRAGGLER_WINDOW
            ):
                self.stale += 1  # an implausible jump, or a late record of the superseded stream
                return False
            self.lost += d - 1
        self.last = seq
        self.accepted += 1
        if self._previous is not None and (seq - self._previous) % SEQUENCE_MODULUS < _HALF:
            self._previous = None  # the new stream has caught up with the old one
        return True


class RDTStream:
    """Datagrams -> the accepted records, with counters and the status latch; no I/O, no clock.

    Only accepted records update the status: a stale or garbage record says nothing about the sensor.
    """

    def __init__(self, tracker: SequenceTracker | None = None) -> None:
        self.tracker = tracker or SequenceTracker()
        self.datagrams = 0
        self.records = 0
        self.malformed = 0
        self.status_latched = 0
        self.last_status = 0

    def feed(self, data: bytes | bytearray | memoryview) -> list[RDTRecord]:
        """Parse one datagram; returns its accepted records in order (empty if none), never raises."""
        self.datagrams += 1
        try:
            records = parse_records(data)
        except RDTError:
            self.malformed += 1
            return []
        self.records += len(records)
        accepted = [r for r in records if self.tracker.accept(r[0])]
        for r in accepted:
            self.last_status = r[2]
            self.status_latched |= r[2]
        return accepted

    def restart(self) -> None:
        """See ``SequenceTracker.restart``."""
        self.tracker.restart()


# 3. Mounting: sensor frame {S} -> platform frame {M} ------------------------------------------------


def _rotation_and_position(rotation: ArrayLike | None, position_m: ArrayLike | None) -> tuple[Array, Array]:
    r = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    p = np.zeros(3) if position_m is None else np.asarray(position_m, dtype=float)
    if r.shape != (3, 3) or p.shape != (3,):
        raise ValueError(f"rotation must be (3, 3) and position_m (3,), got {r.shape} and {p.shape}")
    return r, p


def mounting_matrix(rotation: ArrayLike | None = None, position_m: ArrayLike | None = None) -> Array:
    """The 6x6 map from (f; m about the sensor origin) in {S} to (f; m about Om) in {M}.

    ``f_M = R f_S`` and ``m_Om = R m_S + p x (R f_S)``, i.e. ``[[R, 0], [[p]x R, R]]``.

    Parameters
    ----------
    rotation : array_like, shape (3, 3), optional
        R: sensor axes expressed in {M} (``v_M = R v_S``); identity by default.
    position_m : array_like, shape (3,), optional
        p: the sensor origin in {M} [m]; zero by default.
    """
    r, p = _rotation_and_position(rotation, position_m)
    px = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
    x = np.zeros((6, 6))
    x[:3, :3] = r
    x[3:, 3:] = r
    x[3:, :3] = px @ r
    return x


def sensor_to_platform_wrench(
    wrench_s: ArrayLike, rotation: ArrayLike | None = None, position_m: ArrayLike | None = None
) -> Array:
    """(f [N]; m [N·m] about the sensor origin) in {S} -> (f; m about Om) in {M}, shape (6,).

    See ``mounting_matrix`` for R and p.
    """
    w = np.asarray(wrench_s, dtype=float)
    if w.shape != (6,):
        raise ValueError(f"a wrench has shape (6,), got {w.shape}")
    r, p = _rotation_and_position(rotation, position_m)
    f = r @ w[:3]
    return np.concatenate((f, r @ w[3:] + np.cross(p, f)))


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

        See the module docstring for the sequence.  A tare supersedes a pending one.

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
                    data = sock.recv(_MAX_DATAGRAM)
                    self._on_datagram(data, time.monotonic())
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
        records = self._stream.feed(data)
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
