"""NatNet client: ``NatNetConfig``, the receiver's counters and diagnostics, and ``NatNetClient``.

A background receiver thread on UDP (multicast, or unicast with NAT_CONNECT and periodic NAT_KEEPALIVE)
keeps the latest sample of one rigid body; ``read_pose()`` never blocks.
"""

from __future__ import annotations

import ipaddress
import math
import selectors
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from controlcore.interfaces import PoseSample
from drivers.natnet._pose import Array, MocapTransform, _rotation, _vector3
from drivers.natnet._wire import (
    MAX_PACKET_SIZE,
    NAT_CONNECT,
    NAT_DISCONNECT,
    NAT_FRAMEOFDATA,
    NAT_KEEPALIVE,
    NAT_MODELDEF,
    NAT_REQUEST_MODELDEF,
    NAT_SERVERINFO,
    Frame,
    NatNetConfigError,
    NatNetError,
    NatNetSocketError,
    ServerInfo,
    Version,
    _check_version,
    connect_payload,
    pack_message,
    parse_frame,
    parse_message,
    parse_modeldef,
    parse_server_info,
)

_DRAIN_MAX = 4096  # datagrams read from one socket before the receiver checks its timers again
_PARSE_MAX = 32  # of those, the newest parsed; older ones are skipped (a flood: the sample stays the newest)
_REORDER_WINDOW = 16  # frames: a frame this many numbers behind the latest is late, further back a restart


# --------------------------------------------------------------------------------------------------------
# Configuration


Y_UP_TO_F: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0))
"""Default R_FW: Motive's default Y-up world to {F} z-up, (x, y, z)_W -> (x, -z, y)_F (+90 deg about x)."""
IDENTITY3: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _float_array(value: object, name: str) -> Array:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise NatNetConfigError(f"{name} must be numbers, got {value!r}") from None


def _ipv4(value: object, name: str) -> ipaddress.IPv4Address:
    try:
        return ipaddress.IPv4Address(str(value))
    except ValueError:
        raise NatNetConfigError(f"{name} must be a dotted IPv4 address, got {value!r}") from None


def _port(value: object, name: str, allow_zero: bool) -> None:
    low = 0 if allow_zero else 1
    if not (isinstance(value, int) and not isinstance(value, bool) and low <= value <= 65535):
        raise NatNetConfigError(f"{name} must be an int port in [{low}, 65535], got {value!r}")


def _positive(value: object, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (value > 0 and math.isfinite(value)):
        raise NatNetConfigError(f"{name} must be a positive finite number of seconds, got {value!r}")


@dataclass(frozen=True)
class NatNetConfig:
    """Settings of ``NatNetClient``; every field is validated at construction (``NatNetConfigError``).

    Attributes
    ----------
    server_address : str
        IPv4 address of the Motive host (commands go to ``server_address:command_port``).
    local_address : str
        Local IPv4 address to bind and to join the multicast group on ("0.0.0.0": any interface; set the
        NIC facing Motive when it has several).
    multicast_group : str
        Motive's multicast group (default 239.255.42.99).
    command_port : int
        Server command port (1510).
    data_port : int
        Port to receive frames on (1511); 0 lets the OS choose (tests).
    use_multicast : bool
        True: join ``multicast_group`` on ``data_port`` (Motive's default transmission).  False: unicast,
        NAT_CONNECT then NAT_KEEPALIVE every ``keepalive_period_s``.  Frames are accepted on both sockets.
    rigid_body_id : int
        Streaming id of the platform's rigid body in Motive.
    world_to_fixed_rotation : 3x3 nested tuple
        R_FW, the mocap world's axes in {F}.  Default ``Y_UP_TO_F``: Motive's default Y-up world with z_F
        along the world's up axis y_W and x_F along x_W (a decision: the up axis is the one thing the
        default Motive world and {F} share; the yaw about z_F must be calibrated on the robot).
    world_to_fixed_translation_m : 3-tuple
        t_FW, origin of {W} in {F} [m].
    units_to_m : float
        Metres per scene unit (1.0; Motive streams metres by default, ``UnitsToMillimeters`` gives 1000).
    body_in_mobile_rotation : 3x3 nested tuple
        R_MB, the rigid body's axes in {M} (identity).
    pivot_to_om_m : 3-tuple
        d_M, from the rigid body's pivot to Om, in {M} [m] (zero).
    stream_version : (int, int) or None
        Frame layout to assume until SERVERINFO reports one (None: drop frames until then).
    check_section_sizes : bool
        4.1+: reject frames whose section byte counts disagree with their items.
    stale_after_s : float or None
        If set, ``read_pose`` reports ``valid=False`` when the latest sample is older than this [s].
        None: age is the caller's watchdog's business (``t_s`` is the receive time).
    keepalive_period_s, connect_retry_s : float
        Unicast keep-alive period and CONNECT retry period until SERVERINFO arrives [s].
    """

    server_address: str = "127.0.0.1"
    local_address: str = "0.0.0.0"
    multicast_group: str = "239.255.42.99"
    command_port: int = 1510
    data_port: int = 1511
    use_multicast: bool = True
    rigid_body_id: int = 1
    world_to_fixed_rotation: tuple[tuple[float, ...], ...] = Y_UP_TO_F
    world_to_fixed_translation_m: tuple[float, ...] = (0.0, 0.0, 0.0)
    units_to_m: float = 1.0
    body_in_mobile_rotation: tuple[tuple[float, ...], ...] = IDENTITY3
    pivot_to_om_m: tuple[float, ...] = (0.0, 0.0, 0.0)
    stream_version: tuple[int, int] | None = None
    check_section_sizes: bool = True
    stale_after_s: float | None = None
    keepalive_period_s: float = 1.0
    connect_retry_s: float = 0.5
    transform: MocapTransform = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("world_to_fixed_rotation", "body_in_mobile_rotation"):
            r = _rotation(_float_array(getattr(self, name), name), name)
            object.__setattr__(self, name, tuple(tuple(float(v) for v in row) for row in r))
        for name in ("world_to_fixed_translation_m", "pivot_to_om_m"):
            v = _vector3(_float_array(getattr(self, name), name), name)
            object.__setattr__(self, name, tuple(float(x) for x in v))
        _ipv4(self.server_address, "server_address")
        _ipv4(self.local_address, "local_address")
        if not _ipv4(self.multicast_group, "multicast_group").is_multicast:
            raise NatNetConfigError(f"multicast_group must be a multicast address, got {self.multicast_group!r}")
        _port(self.command_port, "command_port", allow_zero=False)
        _port(self.data_port, "data_port", allow_zero=True)
        if not isinstance(self.use_multicast, bool):
            raise NatNetConfigError("use_multicast must be a bool")
        rid = self.rigid_body_id
        if not (isinstance(rid, int) and not isinstance(rid, bool) and -(2**31) <= rid < 2**31):
            raise NatNetConfigError(f"rigid_body_id must be an int32, got {rid!r}")
        if self.stream_version is not None:
            try:
                object.__setattr__(self, "stream_version", _check_version(self.stream_version))
            except (NatNetError, TypeError, ValueError) as e:
                raise NatNetConfigError(f"stream_version: {e}") from None
        if self.stale_after_s is not None:
            _positive(self.stale_after_s, "stale_after_s")
        _positive(self.keepalive_period_s, "keepalive_period_s")
        _positive(self.connect_retry_s, "connect_retry_s")
        transform = MocapTransform(
            np.array(self.world_to_fixed_rotation),
            np.array(self.world_to_fixed_translation_m),
            self.units_to_m,
            np.array(self.body_in_mobile_rotation),
            np.array(self.pivot_to_om_m),
        )
        object.__setattr__(self, "transform", transform)


# --------------------------------------------------------------------------------------------------------
# Client


@dataclass(frozen=True)
class NatNetStats:
    """Receiver counters since ``connect()``."""

    received: int = 0
    """Datagrams read from either socket."""
    frames: int = 0
    """FRAMEOFDATA datagrams parsed."""
    malformed: int = 0
    """Datagrams the parser rejected (``NatNetError``)."""
    dropped: int = 0
    """Parsed frames not used: layout unknown yet, duplicate or late frame number."""
    absent: int = 0
    """Frames without the configured rigid body (the sample becomes invalid)."""
    lost: int = 0
    """Frames with the body untracked (params bit 0 clear) or an unusable pose (the sample becomes invalid)."""
    errors: int = 0
    """Unexpected exceptions in the receiver (a bug; see ``last_error``), which keeps running."""
    skipped: int = 0
    """Datagrams read but not parsed: more than 32 were waiting at once (a flood), only the newest 32 were."""
    keepalives_sent: int = 0
    last_error: str = ""


@dataclass(frozen=True)
class PoseDiagnostics:
    """What the latest frame said about the configured rigid body."""

    status: str
    """"ok", "tracking_lost", "bad_pose" or "absent"."""
    frame_number: int
    timestamp_s: float
    """Motive's frame timestamp [s]."""
    latency_s: float
    """(transmit - mid_exposure) / HighResClockFrequency [s]; NaN without SERVERINFO's frequency."""
    mean_error_m: float
    residual_y_m: float
    residual_rotation_rad: float


def _socket_error(e: OSError, what: str) -> NatNetSocketError:
    err = NatNetSocketError(f"cannot {what}: {e.strerror or e}")
    err.errno = e.errno
    return err


_NAN_Y = np.full(4, np.nan)
_NAN_Y.flags.writeable = False
_NO_SAMPLE = PoseSample(t_s=-math.inf, y=_NAN_Y, valid=False)


class NatNetClient:
    """A NatNet client tracking one rigid body; implements ``PoseSource``.

    ``connect()`` binds the sockets and starts the receiver thread; it does not wait for the server
    (``wait_for_server`` does).  The thread sends NAT_CONNECT until SERVERINFO arrives (learning the stream
    version), then REQUEST_MODELDEF once, and in unicast NAT_KEEPALIVE every ``keepalive_period_s``.  Every
    FRAMEOFDATA on either socket replaces the latest sample (of a flood, only the newest 32 waiting at once
    are parsed); ``read_pose`` only reads it.

    Use as a context manager: ``with NatNetClient(cfg) as mocap: sample = mocap.read_pose()``.
    """

    def __init__(self, config: NatNetConfig | None = None) -> None:
        self.config = config or NatNetConfig()
        self._transform = self.config.transform
        self._latest: tuple[PoseSample, PoseDiagnostics | None] = (_NO_SAMPLE, None)  # replaced whole, atomically
        self._server_info: ServerInfo | None = None
        self._rigid_body_names: dict[int, str] = {}
        self._counts = dict.fromkeys(
            ("received", "frames", "malformed", "dropped", "absent", "lost", "errors", "skipped"), 0
        )
        self._keepalives = 0
        self._last_error = ""
        self._last_frame: int | None = None
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._got_server = threading.Event()

    # -- lifecycle -------------------------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def connect(self) -> NatNetClient:
        """Bind the sockets and start the receiver (a no-op when already connected).

        Raises
        ------
        NatNetSocketError
            A socket could not be bound or joined to the multicast group; the message names the setting.
        """
        if self.is_connected:
            return self
        c = self.config
        cmd = data = None
        try:
            cmd = self._bind(c.local_address, 0, "local_address (command socket)")
            data_host = "" if c.use_multicast else c.local_address
            data = self._bind(data_host, c.data_port, "local_address/data_port (data socket)")
            if c.use_multicast:
                mreq = socket.inet_aton(c.multicast_group) + socket.inet_aton(c.local_address)
                try:
                    data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
                except OSError as e:
                    what = f"join multicast_group {c.multicast_group} on local_address {c.local_address}"
                    raise _socket_error(e, what) from e
        except BaseException:
            for s in (cmd, data):
                if s is not None:
                    s.close()
            raise
        self._cmd, self._data = cmd, data
        self._stop.clear()
        self._got_server.clear()
        self._latest, self._last_frame, self._server_info = (_NO_SAMPLE, None), None, None
        self._counts = dict.fromkeys(self._counts, 0)
        self._keepalives, self._last_error = 0, ""
        self._thread = threading.Thread(target=self._run, name="natnet-receiver", daemon=True)
        self._thread.start()
        return self

    @staticmethod
    def _bind(host: str, port: int, what: str) -> socket.socket:
        try:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        except OSError as e:
            raise _socket_error(e, "create a UDP socket") from e
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            except OSError:
                pass
            s.bind((host, port))
            s.setblocking(False)
        except OSError as e:
            s.close()
            raise _socket_error(e, f"bind the NatNet {what} to {host or '0.0.0.0'}:{port}") from e
        return s

    def close(self) -> None:
        """Stop the receiver, send NAT_DISCONNECT (unicast) and close the sockets; idempotent."""
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            thread.join(timeout=2.0)
        if self._cmd is not None and not self.config.use_multicast and self._got_server.is_set():
            self._send(NAT_DISCONNECT)
        for s in (self._cmd, self._data):
            if s is not None:
                s.close()
        self._cmd = self._data = None

    disconnect = close

    def __enter__(self) -> NatNetClient:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the PoseSource interface and diagnostics ------------------------------------------------------

    def latest(self) -> tuple[PoseSample, PoseDiagnostics | None]:
        """The latest sample and the diagnostics of the same frame (``read_pose`` rules); never blocks."""
        s, d = self._latest
        stale = self.config.stale_after_s
        if stale is not None and s.valid and time.monotonic() - s.t_s > stale:
            return PoseSample(s.t_s, _NAN_Y, False), d
        return s, d

    def read_pose(self) -> PoseSample:
        """The latest sample of the configured rigid body; never blocks.

        Returns
        -------
        PoseSample
            ``t_s`` = ``time.monotonic()`` when its frame was received [s], ``y`` (read-only, shape (4,))
            [m, m, rad, rad].  ``valid`` is False with NaN ``y`` when the body is untracked or absent in the
            latest frame, or (``stale_after_s``) too old; with nothing received yet ``t_s`` is -inf, so any
            age check trips.
        """
        return self.latest()[0]

    def diagnostics(self) -> PoseDiagnostics | None:
        """What the latest used frame said about the rigid body (residuals, latency), or None."""
        return self._latest[1]

    def stats(self) -> NatNetStats:
        """A snapshot of the receiver's counters."""
        return NatNetStats(**self._counts, keepalives_sent=self._keepalives, last_error=self._last_error)

    @property
    def server_info(self) -> ServerInfo | None:
        return self._server_info

    @property
    def rigid_body_names(self) -> dict[int, str]:
        """Rigid-body names by id from MODELDEF (empty until it arrives)."""
        return dict(self._rigid_body_names)

    @property
    def stream_version(self) -> Version | None:
        """The layout frames are parsed with: SERVERINFO's version, else ``config.stream_version``."""
        info = self._server_info
        return info.stream_version if info is not None else self.config.stream_version

    @property
    def command_address(self) -> tuple[str, int] | None:
        """Bound (host, port) of the command socket (server replies and unicast frames arrive here)."""
        return self._cmd.getsockname() if self._cmd is not None else None

    @property
    def data_address(self) -> tuple[str, int] | None:
        """Bound (host, port) of the data socket."""
        return self._data.getsockname() if self._data is not None else None

    def wait_for_server(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` [s] for SERVERINFO; True if it arrived.  Not for the control loop."""
        return self._got_server.wait(timeout_s)

    # -- receiver ----------------------------------------------------------------------------------------

    def _send(self, message_id: int, payload: bytes = b"") -> None:
        c = self.config
        try:
            assert self._cmd is not None
            self._cmd.sendto(pack_message(message_id, payload), (c.server_address, c.command_port))
        except OSError as e:
            self._last_error = f"send of message {message_id} failed: {e}"

    def _run(self) -> None:
        c = self.config
        sel = selectors.DefaultSelector()
        for s in (self._cmd, self._data):
            assert s is not None
            sel.register(s, selectors.EVENT_READ, s)  # the socket as the key's data: _drain takes a socket
        next_connect = next_keepalive = time.monotonic()
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if not self._got_server.is_set() and now >= next_connect:
                    self._send(NAT_CONNECT, connect_payload())
                    next_connect = now + c.connect_retry_s
                if not c.use_multicast and now >= next_keepalive:
                    self._keepalives += 1
                    self._send(NAT_KEEPALIVE)
                    next_keepalive = now + c.keepalive_period_s
                deadline = now + 0.05  # the stop flag is checked at least this often [s]
                if not self._got_server.is_set():
                    deadline = min(deadline, next_connect)
                if not c.use_multicast:
                    deadline = min(deadline, next_keepalive)
                for key, _ in sel.select(max(0.0, deadline - now)):
                    self._drain(key.data)
        finally:
            sel.close()

    def _drain(self, sock: socket.socket) -> None:
        # Read all that waits first, then parse only the newest _PARSE_MAX: parsing is ~30x slower than
        # reading, so under a flood parsing in order serves the socket buffer's backlog (hundreds of ms old
        # under fresh receive times) and holds the GIL the other receivers and the control loop need.
        batch: deque[tuple[bytes, float]] = deque(maxlen=_PARSE_MAX)
        read = 0
        while read < _DRAIN_MAX:
            try:
                datagram, _ = sock.recvfrom(MAX_PACKET_SIZE + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # e.g. ICMP port unreachable reported on the command socket
                self._last_error = f"receive failed: {e}"
                break
            batch.append((datagram, time.monotonic()))
            read += 1
        self._counts["received"] += read
        self._counts["skipped"] += read - len(batch)
        for datagram, t in batch:
            try:
                self._handle(datagram, t)
            except NatNetError as e:
                self._counts["malformed"] += 1
                self._last_error = str(e)
            except Exception as e:  # never let the receiver die; count it as a bug
                self._counts["errors"] += 1
                self._last_error = f"{type(e).__name__}: {e}"

    def _handle(self, datagram: bytes, t: float) -> None:
        message_id, payload = parse_message(datagram)
        if message_id == NAT_FRAMEOFDATA:
            version = self.stream_version
            if version is None:
                self._counts["dropped"] += 1
                return
            frame = parse_frame(payload, version, check_sizes=self.config.check_section_sizes)
            self._counts["frames"] += 1
            self._use_frame(frame, t)
        elif message_id == NAT_SERVERINFO:
            info = parse_server_info(payload)
            first = self._server_info is None
            self._server_info = info
            self._got_server.set()
            if first:
                try:
                    _check_version(info.stream_version)
                except NatNetError as e:
                    self._last_error = f"server streams {e}"
                self._send(NAT_REQUEST_MODELDEF)
        elif message_id == NAT_MODELDEF:
            version = self.stream_version
            if version is not None:
                self._rigid_body_names = parse_modeldef(payload, version).rigid_bodies

    def _use_frame(self, frame: Frame, t: float) -> None:
        last = self._last_frame
        if last is not None and 0 <= last - frame.frame_number <= _REORDER_WINDOW:
            self._counts["dropped"] += 1  # duplicate (both sockets) or late
            return
        self._last_frame = frame.frame_number
        info = self._server_info
        freq = info.clock_frequency_hz if info is not None else None
        latency = (frame.transmit_ticks - frame.mid_exposure_ticks) / freq if freq else math.nan
        rb = frame.rigid_body(self.config.rigid_body_id)
        nan = math.nan
        if rb is None:
            self._counts["absent"] += 1
            diag = PoseDiagnostics("absent", frame.frame_number, frame.timestamp_s, latency, nan, nan, nan)
            self._latest = (PoseSample(t, _NAN_Y, False), diag)
            return
        err = rb.mean_error * self._transform.units_to_m
        status, pose = "tracking_lost", None
        if rb.tracking_valid:
            try:
                pose = self._transform.convert(rb.position, rb.quaternion)
                status = "ok"
            except ValueError:
                status = "bad_pose"
        if pose is None:
            self._counts["lost"] += 1
            diag = PoseDiagnostics(status, frame.frame_number, frame.timestamp_s, latency, err, nan, nan)
            self._latest = (PoseSample(t, _NAN_Y, False), diag)
            return
        y = pose.y
        y.flags.writeable = False
        diag = PoseDiagnostics(
            status, frame.frame_number, frame.timestamp_s, latency, err, pose.residual_y_m, pose.residual_rotation_rad
        )
        self._latest = (PoseSample(t, y, True), diag)
