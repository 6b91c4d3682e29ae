"""Net F/T RDT without I/O (shared/spec/protocols.md sec. 2): the wire format, ordering and mounting.

Constants, ``RDTCommand``, the errors and ``RDTRecord``; ``build_request``, ``parse_records``,
``pack_records`` and ``counts_to_wrench`` (bytes <-> values); ``SequenceTracker`` and ``RDTStream``
(ordering, loss counting, the status latch; no clock); ``mounting_matrix`` and
``sensor_to_platform_wrench`` (the sensor frame {S} -> the platform frame {M}, moments about Om).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence
from enum import IntEnum
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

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
    After ``restart()`` (a start request was sent) the next record opens a new stream: see the
    ``drivers.netft`` docstring.  Until the new stream catches up with the old one, a record continuing
    the old stream (within ``STRAGGLER_WINDOW``) that does not continue the new one is stale.  A new
    tracker is in the restarted state.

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
