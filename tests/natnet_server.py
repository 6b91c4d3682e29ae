"""A simulated OptiTrack NatNet server on loopback, for the driver tests (a helper, not a test module).

It speaks the wire format of shared/spec/protocols.md §1 with its own ``struct`` builders (written apart
from the driver's parser, so a round trip checks one against the other):

* answers NAT_CONNECT with SERVERINFO (the NatNet version it claims), NAT_REQUEST_MODELDEF with a minimal
  MODELDEF (rigid-body descriptions), counts NAT_KEEPALIVE and NAT_DISCONNECT;
* streams FRAMEOFDATA in the layout of its version (3.x/4.0, or 4.1+ with byte counts and assets), with
  optional marker sets, legacy markers, skeletons, assets, labeled markers, force plates and devices;
* sends malformed and truncated datagrams on demand (``malformed_datagram``).

It sends only to loopback: unicast to 127.0.0.0/8 addresses, or (``enable_multicast``) to a multicast group
through the loopback interface with TTL 0, so nothing leaves the host.
"""

from __future__ import annotations

import ipaddress
import math
import random
import select
import socket
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

CONNECT, SERVERINFO, REQUEST, RESPONSE, REQUEST_MODELDEF, MODELDEF = 0, 1, 2, 3, 4, 5
FRAMEOFDATA, DISCONNECT, KEEPALIVE = 7, 9, 10
CLOCK_HZ = 10_000_000  # HighResClockFrequency of the simulated host [ticks/s]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Body:
    """A rigid body as streamed: pivot position [scene units] and quaternion x, y, z, w in the world {W}."""

    id: int
    position: Vec3
    quaternion: tuple[float, float, float, float]
    mean_error: float = 1.0e-4
    params: int = 0x01  # bit 0: tracking valid


@dataclass(frozen=True)
class Marker:
    """A labeled (or asset) marker record, 26 bytes on the wire."""

    id: int
    position: Vec3
    size: float = 0.014
    params: int = 0x04
    residual: float = 1.0e-4


@dataclass(frozen=True)
class Extras:
    """Frame sections besides the top-level rigid bodies (the parser must skip all of them)."""

    marker_sets: tuple[tuple[str, tuple[Vec3, ...]], ...] = ()
    legacy_markers: tuple[Vec3, ...] = ()
    skeletons: tuple[tuple[int, tuple[Body, ...]], ...] = ()
    assets: tuple[tuple[int, tuple[Body, ...], tuple[Marker, ...]], ...] = ()  # written from 4.1 on only
    labeled_markers: tuple[Marker, ...] = ()
    force_plates: tuple[tuple[int, tuple[tuple[float, ...], ...]], ...] = ()  # id, channels of frames
    devices: tuple[tuple[int, tuple[tuple[float, ...], ...]], ...] = ()

    @classmethod
    def busy(cls) -> Extras:
        """Some of everything, including a skeleton bone and an asset body that reuse the tracked id 1."""
        bone = Body(1, (9.0, 9.0, 9.0), (0.0, 0.0, 0.0, 1.0))
        return cls(
            marker_sets=(("platform", ((0.1, 0.2, 0.3), (0.4, 0.5, 0.6))), ("all", ()), ("", ((1.0, 2.0, 3.0),))),
            legacy_markers=((0.0, 1.0, 2.0), (3.0, 4.0, 5.0), (6.0, 7.0, 8.0)),
            skeletons=((7, (bone, Body(65538, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0, 1.0)))), (8, ())),
            assets=((3, (bone,), (Marker(5, (1.0, 2.0, 3.0)), Marker(6, (4.0, 5.0, 6.0)))),),
            labeled_markers=tuple(Marker((1 << 16) | i, (0.1 * i, 0.2, 0.3)) for i in range(5)),
            force_plates=((1, ((1.0, 2.0, 3.0), (4.0,), ())), (2, ())),
            devices=((4, ((0.5, 0.25),)),),
        )


@dataclass(frozen=True)
class Suffix:
    """The frame suffix: timecode, timestamp [s], host ticks, PTP stamps (4.1+) and frame params."""

    timecode: int = 0
    timecode_sub: int = 0
    timestamp_s: float = 0.0
    mid_exposure: int = 0
    data_received: int = 0
    transmit: int = 0
    ptp_sec: int = 0
    ptp_frac: int = 0
    params: int = 0


# ------------------------------------------------------------------------------------------------------
# Builders (pure)


def pack(message_id: int, payload: bytes = b"") -> bytes:
    """Header (u16 id, u16 payload length) plus payload."""
    return struct.pack("<HH", message_id, len(payload)) + payload


def _sized(v41: bool, count: int, body: bytes) -> bytes:
    return struct.pack("<i", count) + (struct.pack("<i", len(body)) if v41 else b"") + body


def _body(b: Body) -> bytes:
    return struct.pack("<i3f4ffh", b.id, *b.position, *b.quaternion, b.mean_error, b.params)


def _marker(m: Marker) -> bytes:
    return struct.pack("<i3ffhf", m.id, *m.position, m.size, m.params, m.residual)


def _channels(items: tuple[tuple[int, tuple[tuple[float, ...], ...]], ...]) -> bytes:
    out = b""
    for item_id, channels in items:
        out += struct.pack("<ii", item_id, len(channels))
        for frames in channels:
            out += struct.pack(f"<i{len(frames)}f", len(frames), *frames)
    return out


def frame_payload(
    version: tuple[int, int],
    frame_number: int,
    bodies: Sequence[Body],
    extras: Extras = Extras(),
    suffix: Suffix = Suffix(),
    *,
    ptp_in_40: bool = False,
) -> bytes:
    """A FRAMEOFDATA payload in the layout of ``version`` (3.x/4.0, or 4.1+ with byte counts and assets).

    ``ptp_in_40`` writes the PTP stamps in a 4.0 frame too (as the SDK's Python sample reads them).
    """
    v41 = tuple(version) >= (4, 1)
    e = extras
    out = struct.pack("<i", frame_number)
    sets = b"".join(n.encode() + b"\0" + struct.pack(f"<i{3 * len(m)}f", len(m), *sum(m, ())) for n, m in e.marker_sets)
    out += _sized(v41, len(e.marker_sets), sets)
    out += _sized(v41, len(e.legacy_markers), b"".join(struct.pack("<3f", *p) for p in e.legacy_markers))
    out += _sized(v41, len(bodies), b"".join(_body(b) for b in bodies))
    skel = b"".join(struct.pack("<ii", sid, len(bs)) + b"".join(_body(b) for b in bs) for sid, bs in e.skeletons)
    out += _sized(v41, len(e.skeletons), skel)
    if v41:
        assets = b"".join(
            struct.pack("<ii", aid, len(bs))
            + b"".join(_body(b) for b in bs)
            + struct.pack("<i", len(ms))
            + b"".join(_marker(m) for m in ms)
            for aid, bs, ms in e.assets
        )
        out += _sized(v41, len(e.assets), assets)
    out += _sized(v41, len(e.labeled_markers), b"".join(_marker(m) for m in e.labeled_markers))
    out += _sized(v41, len(e.force_plates), _channels(e.force_plates))
    out += _sized(v41, len(e.devices), _channels(e.devices))
    s = suffix
    out += struct.pack("<IId", s.timecode, s.timecode_sub, s.timestamp_s)
    out += struct.pack("<QQQ", s.mid_exposure, s.data_received, s.transmit)
    if v41 or (tuple(version) == (4, 0) and ptp_in_40):
        out += struct.pack("<II", s.ptp_sec, s.ptp_frac)
    out += struct.pack("<hi", s.params, 0)
    return out


def server_info_payload(
    version: tuple[int, int],
    app_name: str = "Motive",
    app_version: tuple[int, int, int, int] = (3, 1, 0, 0),
    clock_hz: int = CLOCK_HZ,
    data_port: int = 1511,
    multicast: bool = False,
    group: str = "239.255.42.99",
) -> bytes:
    """SERVERINFO: char[256] name, u8[4] app version, u8[4] NatNet version, u64 clock, u16 port, u8, u8[4]."""
    out = app_name.encode().ljust(256, b"\0")[:256]
    out += bytes(app_version) + bytes((version[0], version[1], 0, 0))
    return out + struct.pack("<QHB", clock_hz, data_port, int(multicast)) + socket.inet_aton(group)


def modeldef_payload(version: tuple[int, int], names: dict[int, str]) -> bytes:
    """A minimal MODELDEF: one rigid-body description (type 1) per entry, three markers each."""
    major = version[0]
    v41 = tuple(version) >= (4, 1)
    out = struct.pack("<i", len(names))
    for body_id, name in names.items():
        desc = name.encode() + b"\0" + struct.pack("<ii3f", body_id, -1, 0.0, 0.0, 0.0)
        offsets = ((0.1, 0.0, 0.0), (0.0, 0.1, 0.0), (0.0, 0.0, 0.1))
        desc += struct.pack("<i", 3) + b"".join(struct.pack("<3f", *o) for o in offsets)
        desc += struct.pack("<3i", 0, 0, 0)
        if major >= 4:
            desc += b"".join(f"{name}_{i}".encode() + b"\0" for i in range(3))
        out += struct.pack("<i", 1) + (struct.pack("<i", len(desc)) if v41 else b"") + desc
    return out


MALFORMED_KINDS = (
    "garbage",
    "short_header",
    "truncated",
    "truncated_consistent",
    "trailing",
    "huge_count",
    "negative_count",
    "bad_end",
    "bad_byte_count",
    "unterminated_name",
)


def malformed_datagram(kind: str, version: tuple[int, int], bodies: Sequence[Body], seed: int = 0) -> bytes:
    """A FRAMEOFDATA datagram broken in one way (``MALFORMED_KINDS``); the parser must reject each."""
    good = frame_payload(version, 1, bodies)
    rng = random.Random(seed)
    if kind == "garbage":
        return pack(FRAMEOFDATA, bytes(rng.randrange(256) for _ in range(rng.randrange(8, 200))))
    if kind == "short_header":
        return b"\x07"
    if kind == "truncated":  # header still says the full length
        return pack(FRAMEOFDATA, good)[: 4 + len(good) // 2]
    if kind == "truncated_consistent":  # header matches the cut payload
        return pack(FRAMEOFDATA, good[: len(good) - 7])
    if kind == "trailing":
        return pack(FRAMEOFDATA, good + b"\0\0\0")
    v41 = tuple(version) >= (4, 1)
    rb_count_at = 4 + 2 * (8 if v41 else 4)
    if kind == "huge_count":
        return pack(FRAMEOFDATA, good[:rb_count_at] + struct.pack("<i", 1_000_000) + good[rb_count_at + 4 :])
    if kind == "negative_count":
        return pack(FRAMEOFDATA, good[:rb_count_at] + struct.pack("<i", -1) + good[rb_count_at + 4 :])
    if kind == "bad_end":
        return pack(FRAMEOFDATA, good[:-4] + struct.pack("<i", 1))
    if kind == "bad_byte_count":
        if not v41:  # before 4.1 there are no byte counts: break the device count instead
            return pack(FRAMEOFDATA, good[:-50] + struct.pack("<i", 3) + good[-46:])
        return pack(FRAMEOFDATA, good[: rb_count_at + 4] + struct.pack("<i", 37) + good[rb_count_at + 8 :])
    if kind == "unterminated_name":
        sized = struct.pack("<i", 0) if v41 else b""
        return pack(FRAMEOFDATA, struct.pack("<ii", 9, 1) + sized + b"name-without-end")
    raise ValueError(f"unknown malformed kind {kind!r}")


# ------------------------------------------------------------------------------------------------------
# Poses


def _matrix(rows: Sequence[Sequence[float]]) -> np.ndarray:
    return np.asarray(rows, dtype=float).reshape(3, 3)


def mocap_pose_from_platform(
    y: Sequence[float],
    world_to_fixed_rotation: Sequence[Sequence[float]],
    world_to_fixed_translation_m: Sequence[float] = (0.0, 0.0, 0.0),
    units_to_m: float = 1.0,
    body_in_mobile_rotation: Sequence[Sequence[float]] = ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    pivot_to_om_m: Sequence[float] = (0.0, 0.0, 0.0),
) -> tuple[Vec3, tuple[float, float, float, float]]:
    """Where Motive sees the platform's rigid body for the pose y = (xm, zm, theta, psi) [m, m, rad, rad].

    Om = (xm, 0, zm) and R_FM = Ry(theta) Rz(psi) in {F} (kinematics.md §2.2; built here with scipy's
    intrinsic "YZ" Euler angles, independently of the driver), the body at R_FB = R_FM R_MB with its pivot
    at Om - R_FM d_M, then expressed in the world: p_W = R_FW^T (p_F - t_FW) / s, R_WB = R_FW^T R_FB.

    Returns
    -------
    position : 3 floats, scene units
    quaternion : x, y, z, w
    """
    xm, zm, theta, psi = (float(v) for v in y)
    r_fw = _matrix(world_to_fixed_rotation)
    r_fm = Rotation.from_euler("YZ", [theta, psi]).as_matrix()
    r_fb = r_fm @ _matrix(body_in_mobile_rotation)
    pivot_f = np.array([xm, 0.0, zm]) - r_fm @ np.asarray(pivot_to_om_m, dtype=float)
    p_w = r_fw.T @ (pivot_f - np.asarray(world_to_fixed_translation_m, dtype=float)) / units_to_m
    q = Rotation.from_matrix(r_fw.T @ r_fb).as_quat()  # scalar last: x, y, z, w
    return (float(p_w[0]), float(p_w[1]), float(p_w[2])), (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


# ------------------------------------------------------------------------------------------------------
# Server


@dataclass(frozen=True)
class SentFrame:
    frame_number: int
    t_send: float  # time.monotonic() just before sendto [s]
    bodies: tuple[Body, ...]


def _loopback(host: str) -> bool:
    try:
        return ipaddress.IPv4Address(host).is_loopback
    except ValueError:
        return False


@dataclass
class SimNatNetServer:
    """A NatNet server on 127.0.0.1 with an OS-chosen command port; use as a context manager.

    Frames go to every client that sent NAT_CONNECT (to the address it sent from, as Motive's unicast
    does) plus ``extra_targets``.
    """

    version: tuple[int, int] = (4, 1)
    app_name: str = "Motive"
    answer_connect: bool = True
    body_names: dict[int, str] = field(default_factory=lambda: {1: "platform"})
    latency_ticks: int = 20_000  # transmit - mid-exposure [ticks] = 2 ms at CLOCK_HZ
    host: str = "127.0.0.1"
    stream_to_clients: bool = True  # False: frames go only to extra_targets and the multicast group

    def __post_init__(self) -> None:
        if not _loopback(self.host):
            raise ValueError("the simulated server binds loopback only")
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((self.host, 0))
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._stream_thread: threading.Thread | None = None
        self._stream_stop = threading.Event()
        self._frame_number = 0
        self._multicast: tuple[str, int] | None = None
        self.clients: list[tuple[str, int]] = []
        self.extra_targets: list[tuple[str, int]] = []
        self.connects = 0
        self.keepalives = 0
        self.disconnects = 0
        self.modeldef_requests = 0
        self.sent: list[SentFrame] = []
        self._client_seen = threading.Event()

    # -- lifecycle --

    @property
    def command_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def start(self) -> SimNatNetServer:
        self._thread = threading.Thread(target=self._serve, name="sim-natnet-server", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.stop_stream()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> SimNatNetServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def wait_for_client(self, timeout_s: float) -> bool:
        return self._client_seen.wait(timeout_s)

    def enable_multicast(self, group: str, port: int) -> None:
        """Also stream to ``group:port`` through the loopback interface with TTL 0 (never leaves the host)."""
        self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        self._multicast = (group, port)

    # -- sending --

    def _send(self, data: bytes, addr: tuple[str, int]) -> None:
        if not (_loopback(addr[0]) or addr == self._multicast):
            raise ValueError(f"the simulated server sends to loopback only, not {addr}")
        try:
            self._sock.sendto(data, addr)
        except OSError:
            pass  # a client that went away

    def _targets(self, to: tuple[str, int] | None) -> list[tuple[str, int]]:
        if to is not None:
            return [to]
        with self._lock:
            targets = [*(self.clients if self.stream_to_clients else ()), *self.extra_targets]
        return targets + ([self._multicast] if self._multicast else [])

    def send_datagram(self, data: bytes, to: tuple[str, int] | None = None) -> None:
        for addr in self._targets(to):
            self._send(data, addr)

    def send_frame(
        self,
        bodies: Sequence[Body],
        extras: Extras = Extras(),
        to: tuple[str, int] | None = None,
        frame_number: int | None = None,
    ) -> SentFrame:
        """Build and send one frame now (frame numbers count up unless given); returns its record."""
        with self._lock:
            if frame_number is None:
                self._frame_number += 1
                frame_number = self._frame_number
        ticks = time.monotonic_ns() // (1_000_000_000 // CLOCK_HZ)
        suffix = Suffix(
            timestamp_s=frame_number / 120.0,
            mid_exposure=ticks - self.latency_ticks,
            data_received=ticks - self.latency_ticks // 2,
            transmit=ticks,
            ptp_sec=int(time.time()),
        )
        datagram = pack(FRAMEOFDATA, frame_payload(self.version, frame_number, bodies, extras, suffix))
        record = SentFrame(frame_number, time.monotonic(), tuple(bodies))
        self.send_datagram(datagram, to)
        with self._lock:
            self.sent.append(record)
        return record

    def send_malformed(self, kind: str, bodies: Sequence[Body] = (), to: tuple[str, int] | None = None) -> None:
        self.send_datagram(malformed_datagram(kind, self.version, bodies or [Body(1, (0, 0, 0), (0, 0, 0, 1))]), to)

    def stream(
        self,
        bodies_at: Callable[[int, float], Sequence[Body]],
        rate_hz: float = 120.0,
        duration_s: float = 1.0,
        extras: Extras = Extras(),
    ) -> None:
        """Stream ``bodies_at(k, t_s)`` at ``rate_hz`` on absolute deadlines for ``duration_s``, in a thread."""
        self.stop_stream()
        self._stream_stop.clear()

        def run() -> None:
            t0 = time.monotonic()
            for k in range(math.ceil(duration_s * rate_hz)):
                deadline = t0 + k / rate_hz
                delay = deadline - time.monotonic()
                if self._stream_stop.wait(delay) if delay > 0 else self._stream_stop.is_set():
                    return
                self.send_frame(bodies_at(k, k / rate_hz), extras)

        self._stream_thread = threading.Thread(target=run, name="sim-natnet-stream", daemon=True)
        self._stream_thread.start()

    def wait_stream(self, timeout_s: float) -> None:
        if self._stream_thread is not None:
            self._stream_thread.join(timeout_s)

    def stop_stream(self) -> None:
        self._stream_stop.set()
        self.wait_stream(2.0)

    # -- command channel --

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._sock], [], [], 0.05)
                if not ready:
                    continue
                data, addr = self._sock.recvfrom(65536)
            except OSError:
                continue
            if len(data) < 4 or not _loopback(addr[0]):
                continue
            message_id = struct.unpack_from("<H", data)[0]
            if message_id == CONNECT:
                with self._lock:
                    self.connects += 1
                    if addr not in self.clients:
                        self.clients.append(addr)
                self._client_seen.set()
                if self.answer_connect:
                    self._send(pack(SERVERINFO, server_info_payload(self.version, self.app_name)), addr)
            elif message_id == REQUEST_MODELDEF:
                self.modeldef_requests += 1
                self._send(pack(MODELDEF, modeldef_payload(self.version, self.body_names)), addr)
            elif message_id == KEEPALIVE:
                self.keepalives += 1
            elif message_id == DISCONNECT:
                self.disconnects += 1
                with self._lock:
                    if addr in self.clients:
                        self.clients.remove(addr)
            elif message_id == REQUEST:
                self._send(pack(RESPONSE, struct.pack("<i", 0)), addr)
