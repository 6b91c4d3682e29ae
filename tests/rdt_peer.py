"""A simulated ATI Net F/T / Schunk NetBox: the RDT side of the box, on 127.0.0.1 only.

Written from shared/spec/protocols.md sec. 2 with its own packing, independently of drivers/netft,
so that one misreading of the wire format cannot cancel out between driver and peer.

Behaviour:

* one UDP socket on 127.0.0.1 with an OS-chosen port; requests are 8 bytes ``>HHI`` with header 0x1234,
  anything else is counted in ``invalid`` and ignored;
* 0x0002 (and 0x0004) start real-time streaming (one record per datagram), 0x0003 buffered streaming
  (``buffer_size`` records per datagram), to the address and port that sent the request; the newest
  command wins, rdt_sequence restarts at ``start_sequence`` (1, as the box) on each start request and
  wraps at 2**32; ft_sequence counts every record sent since the peer started (also wrapping);
  a non-zero sample_count stops the stream after that many records;
* 0x0000 stops; 0x0042 takes the current load as bias, so that later records read (load - bias); with
  ``bias_stops_streaming`` it also stops the stream (one reading of "the newest command wins");
* records are sent at ``rate_hz`` on absolute deadlines; a peer that falls more than 50 ms behind skips
  ahead instead of bursting.

Faults to inject (all thread-safe, applied to the next datagrams): ``drop``, ``reorder`` (swap pairs),
``duplicate``, ``send_garbage`` (raw datagrams), ``set_status`` (non-zero status word), ``ignore``
(ignore the next n requests of one command, e.g. the first start request).
"""

from __future__ import annotations

import math
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Sequence

__all__ = [
    "CMD_BIAS",
    "CMD_BUFFERED",
    "CMD_REALTIME",
    "CMD_STOP",
    "RDTPeer",
    "encode_record",
    "wrench_to_counts",
]

HEADER = 0x1234
CMD_STOP = 0x0000
CMD_REALTIME = 0x0002
CMD_BUFFERED = 0x0003
CMD_MULTI_UNIT = 0x0004
CMD_RESET_LATCH = 0x0041
CMD_BIAS = 0x0042
START_COMMANDS = frozenset({CMD_REALTIME, CMD_BUFFERED, CMD_MULTI_UNIT})
MODULUS = 1 << 32
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1
_REQUEST = struct.Struct(">HHI")
_RECORD = struct.Struct(">IIIiiiiii")


def wrench_to_counts(wrench: Sequence[float], cpf: float, cpt: float) -> tuple[int, ...]:
    """(Fx, Fy, Fz [N], Tx, Ty, Tz [N·m]) -> counts, rounded and clipped to int32."""
    if len(wrench) != 6:
        raise ValueError("a wrench has 6 components")
    scales = (cpf, cpf, cpf, cpt, cpt, cpt)
    return tuple(min(_I32_MAX, max(_I32_MIN, round(float(w) * s))) for w, s in zip(wrench, scales, strict=True))


def encode_record(rdt_sequence: int, ft_sequence: int, status: int, counts: Sequence[int]) -> bytes:
    """One 36-byte big-endian RDT record."""
    return _RECORD.pack(rdt_sequence % MODULUS, ft_sequence % MODULUS, status % MODULUS, *counts)


class RDTPeer:
    """A fake Net F/T box on 127.0.0.1 (see the module docstring).

    Parameters
    ----------
    rate_hz : float
        Record rate [Hz].
    cpf, cpt : float
        Counts per N and per N·m.
    buffer_size : int
        Records per datagram in buffered mode.
    start_sequence : int
        rdt_sequence of the first record of each stream (1 on a real box).
    ft_start : int
        ft_sequence of the first record sent.
    bias_stops_streaming : bool
        Whether a bias request also stops the stream.
    wrench : sequence of 6 float
        Initial load on the sensor, in the sensor frame [N, N·m].
    """

    def __init__(
        self,
        *,
        rate_hz: float = 1000.0,
        cpf: float = 1e6,
        cpt: float = 1e6,
        buffer_size: int = 4,
        start_sequence: int = 1,
        ft_start: int = 1000,
        bias_stops_streaming: bool = False,
        wrench: Sequence[float] = (0.0,) * 6,
    ) -> None:
        if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= 20_000.0):
            raise ValueError("rate_hz must be in (0, 20000]")
        if buffer_size < 1:
            raise ValueError("buffer_size must be >= 1")
        self.rate_hz = float(rate_hz)
        self.cpf, self.cpt = float(cpf), float(cpt)
        self.buffer_size = int(buffer_size)
        self.start_sequence = int(start_sequence) % MODULUS
        self.bias_stops_streaming = bool(bias_stops_streaming)
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.setblocking(False)
        self._thread: threading.Thread | None = None
        # device state (peer thread), settable load and injections (lock)
        self._load = wrench_to_counts(wrench, self.cpf, self.cpt)
        self._bias: tuple[int, ...] = (0,) * 6
        self._status = 0
        self._client: tuple[str, int] | None = None
        self._streaming = False
        self._command = CMD_REALTIME
        self._seq = self.start_sequence
        self._ft = int(ft_start) % MODULUS
        self._remaining: int | None = None
        self._next_t = 0.0
        self._pending: list[bytes] = []
        self._held: bytes | None = None
        self._drop = self._reorder = self._duplicate = 0
        self._ignore: dict[int, int] = {}
        self._garbage: deque[bytes] = deque()
        self._log: list[tuple[float, int, int]] = []
        self.invalid = 0
        self.ignored = 0
        self.records_sent = 0
        self.datagrams_sent = 0
        self.dropped = 0
        self.duplicated = 0
        self.reordered = 0

    # lifecycle --------------------------------------------------------------------------------------

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) to send requests to."""
        host, port = self._sock.getsockname()
        return host, port

    @property
    def port(self) -> int:
        return self.address[1]

    def start(self) -> RDTPeer:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="rdt-peer", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        self._closed.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._sock.close()

    def __enter__(self) -> RDTPeer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # control from the test --------------------------------------------------------------------------

    def set_wrench(self, wrench: Sequence[float]) -> None:
        """The load on the sensor from now on, sensor frame [N, N·m]."""
        counts = wrench_to_counts(wrench, self.cpf, self.cpt)
        with self._lock:
            self._load = counts

    def set_status(self, status: int) -> None:
        """The status word of the records from now on (0 = OK)."""
        with self._lock:
            self._status = int(status) % MODULUS

    def drop(self, n: int = 1) -> None:
        """Do not send the next n datagrams (their sequence numbers are used up)."""
        with self._lock:
            self._drop += int(n)

    def reorder(self, n: int = 1) -> None:
        """Swap the next n pairs of datagrams (B goes out before A)."""
        with self._lock:
            self._reorder += int(n)

    def duplicate(self, n: int = 1) -> None:
        """Send each of the next n datagrams twice."""
        with self._lock:
            self._duplicate += int(n)

    def send_garbage(self, *payloads: bytes) -> None:
        """Send raw datagrams to the client (as soon as one is known)."""
        with self._lock:
            self._garbage.extend(bytes(p) for p in payloads)

    def ignore(self, command: int, n: int = 1) -> None:
        """Ignore the next n requests carrying ``command`` (as if UDP lost them)."""
        with self._lock:
            self._ignore[command] = self._ignore.get(command, 0) + int(n)

    # observation ------------------------------------------------------------------------------------

    @property
    def commands(self) -> list[tuple[float, int, int]]:
        """Every well-formed request received: (time.monotonic() [s], command, sample_count)."""
        with self._lock:
            return list(self._log)

    def count(self, command: int) -> int:
        """How many requests carrying ``command`` arrived (ignored ones included)."""
        return sum(1 for _, c, _ in self.commands if c == command)

    @property
    def streaming(self) -> bool:
        return self._streaming

    @property
    def client(self) -> tuple[str, int] | None:
        return self._client

    @property
    def garbage_pending(self) -> int:
        with self._lock:
            return len(self._garbage)

    # peer thread ------------------------------------------------------------------------------------

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        while not self._closed.is_set():
            now = time.monotonic()
            timeout = max(0.0, min(0.02, self._next_t - now)) if self._streaming else 0.02
            if self._garbage:
                timeout = 0.0
            try:
                readable = select.select([self._sock], [], [], timeout)[0]
            except (OSError, ValueError):
                return
            if readable:
                self._read_requests()
            self._flush_garbage()
            now = time.monotonic()
            if self._streaming and now >= self._next_t:
                self._emit()
                self._next_t += period
                if now - self._next_t > 0.05:
                    self._next_t = now + period

    def _read_requests(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self._handle(data, addr)

    def _handle(self, data: bytes, addr: tuple[str, int]) -> None:
        if len(data) != _REQUEST.size:
            self.invalid += 1
            return
        header, command, count = _REQUEST.unpack(data)
        if header != HEADER:
            self.invalid += 1
            return
        with self._lock:
            self._log.append((time.monotonic(), command, count))
            if self._ignore.get(command, 0) > 0:
                self._ignore[command] -= 1
                self.ignored += 1
                return
            load = self._load
        if command == CMD_STOP:
            self._streaming = False
            self._pending.clear()
            self._held = None
        elif command in START_COMMANDS:
            self._client = addr
            self._command = command
            self._seq = self.start_sequence
            self._remaining = count or None
            self._pending.clear()
            self._held = None
            self._next_t = time.monotonic()
            self._streaming = True
        elif command == CMD_BIAS:
            self._bias = load
            if self.bias_stops_streaming:
                self._streaming = False
                self._pending.clear()
        # CMD_RESET_LATCH and unknown commands: nothing to do here

    def _emit(self) -> None:
        with self._lock:
            load, status = self._load, self._status
        counts = [min(_I32_MAX, max(_I32_MIN, c - b)) for c, b in zip(load, self._bias, strict=True)]
        self._pending.append(encode_record(self._seq, self._ft, status, counts))
        self._seq = (self._seq + 1) % MODULUS
        self._ft = (self._ft + 1) % MODULUS
        self.records_sent += 1
        if self._remaining is not None:
            self._remaining -= 1
        per_datagram = self.buffer_size if self._command == CMD_BUFFERED else 1
        if len(self._pending) >= per_datagram or self._remaining == 0:
            self._send_datagram(b"".join(self._pending))
            self._pending.clear()
        if self._remaining == 0:
            self._streaming = False

    def _send_datagram(self, data: bytes) -> None:
        with self._lock:
            if self._drop > 0:
                self._drop -= 1
                self.dropped += 1
                return
            held, self._held = self._held, None
            if held is None and self._reorder > 0:
                self._reorder -= 1
                self._held = data
                return
            twice = self._duplicate > 0
            if twice:
                self._duplicate -= 1
        self._sendto(data)
        if held is not None:
            self._sendto(held)
            self.reordered += 1
        if twice:
            self._sendto(data)
            self.duplicated += 1

    def _flush_garbage(self) -> None:
        if self._client is None:
            return
        while True:
            with self._lock:
                if not self._garbage:
                    return
                payload = self._garbage.popleft()
            self._sendto(payload, count=False)

    def _sendto(self, data: bytes, count: bool = True) -> None:
        if self._client is None:
            return
        try:
            self._sock.sendto(data, self._client)
        except OSError:
            return
        if count:
            self.datagrams_sent += 1
