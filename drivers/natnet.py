"""OptiTrack NatNet motion capture behind the control core's ``PoseSource`` (shared/spec/protocols.md §1).

Three layers, from the wire up:

* **Parser** (pure functions, no sockets): ``parse_message`` checks the 4-byte header, ``parse_server_info``
  reads SERVERINFO (the stream version), ``parse_frame`` reads FRAMEOFDATA for stream versions 3.0, 3.1, 4.0
  and 4.1+ (the ``[+sz]`` byte counts and the asset section from 4.1 on), skipping marker sets, legacy
  markers, skeletons, assets, labeled markers, force plates and devices to reach the suffix, and
  ``parse_modeldef`` reads the rigid-body names of MODELDEF.  Anything malformed, truncated or oversized
  raises ``NatNetError`` (a ``ValueError``), never ``IndexError`` or ``struct.error``.
* **Pose conversion** (``MocapTransform``): the tracked rigid body's pose in the motion-capture world {W}
  to the platform pose y = (xm, zm, theta, psi) [m, m, rad, rad] of shared/spec/kinematics.md §2.
* **Client** (``NatNetClient``, configured by ``NatNetConfig``): a background receiver thread on UDP
  (multicast, or unicast with NAT_CONNECT and periodic NAT_KEEPALIVE) keeps the latest sample of one rigid
  body; ``read_pose()`` never blocks.

Frames.  With p_W a position streamed by Motive [scene units] and s = ``units_to_m`` [m per unit]:

    p_F = R_FW (s p_W) + t_FW          R_FB = R_FW R_WB(q)          R_FM = R_FB R_MB^T
    Om_F = p_F + R_FM d_M              y = (Om_F[0], Om_F[2], atan2(R13, R33), atan2(R21, R22)) of R_FM

R_WB(q) is the streamed quaternion (x, y, z, w on the wire), R_MB the rigid body's orientation in {M}
(columns: the body axes in {M} coordinates) and d_M the vector from the rigid body's pivot to Om in {M} [m].
Om_F[1] should be ~0 (the central limb moves in y = 0) and R_FM should belong to the family
Ry(theta) Rz(psi); both residuals are reported as diagnostics, never folded into y.

Default world mapping (a decision, see ``NatNetConfig``): Motive streams Y-up by default, so the default
R_FW is the +90 deg rotation about x, (x, y, z)_W -> (x, -z, y)_F: x is kept, the world's up axis y_W becomes
z_F (z points from the fixed platform to the mobile one) and the frame stays right-handed.  It fixes only
the up axis: the yaw about z_F and the translation t_FW depend on where the ground plane was set and must
be measured on the installed robot (calibrate them, or stream Z-up and set R_FW accordingly).
The lab's own node (kinematics.md [S1], ``PRModel::OptiTrack::PosOriPM``) avoids that calibration by
building {F} and {M} from three labeled markers on each platform every frame; this driver tracks one rigid
body and takes R_FW, t_FW from its configuration instead.
"""

from __future__ import annotations

import ipaddress
import math
import selectors
import socket
import struct
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore.interfaces import PoseSample

__all__ = [
    "IDENTITY3",
    "MAX_PACKET_SIZE",
    "NAT_CONNECT",
    "NAT_DISCONNECT",
    "NAT_FRAMEOFDATA",
    "NAT_KEEPALIVE",
    "NAT_MODELDEF",
    "NAT_REQUEST_MODELDEF",
    "NAT_SERVERINFO",
    "Y_UP_TO_F",
    "Frame",
    "MocapTransform",
    "ModelDef",
    "NatNetClient",
    "NatNetConfig",
    "NatNetConfigError",
    "NatNetError",
    "NatNetSocketError",
    "NatNetStats",
    "PlatformPose",
    "PoseDiagnostics",
    "RigidBody",
    "ServerInfo",
    "connect_payload",
    "pack_message",
    "parse_frame",
    "parse_message",
    "parse_modeldef",
    "parse_server_info",
    "platform_rotation",
    "quaternion_to_matrix",
]

Array = NDArray[np.float64]
Version = tuple[int, int]

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

MAX_PACKET_SIZE = 100_000  # bytes, the SDK's MAX_PACKETSIZE (a receive buffer of at least 64 KiB)
SERVERINFO_SIZE_V3 = 279  # bytes: char[256], u8[4], u8[4], u64, u16, u8, u8[4]
SERVERINFO_SIZE_V2 = 264  # bytes: char[256], u8[4], u8[4]
CONNECT_SDK_VERSION = (4, 1, 0, 0)  # the NatNet version our CONNECT asks for (bytes 265-268)
_DRAIN_MAX = 256  # datagrams read from one socket before the receiver checks its timers again
_REORDER_WINDOW = 16  # frames: a frame this many numbers behind the latest is late, further back a restart


class NatNetError(ValueError):
    """A NatNet packet is malformed, truncated, oversized or of an unsupported stream version."""


class NatNetConfigError(ValueError):
    """A ``NatNetConfig`` field is invalid; the message names the field."""


class NatNetSocketError(OSError):
    """A socket could not be created, bound or joined to the multicast group (message names the setting)."""


# --------------------------------------------------------------------------------------------------------
# Parser


_HEADER = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_RIGID_BODY = struct.Struct("<i3f4ffh")  # 38 bytes: id, x y z, qx qy qz qw, mean error, params
_MARKER = struct.Struct("<i3ffhf")  # 26 bytes: id, x y z, size, params, residual
_SUFFIX_TIME = struct.Struct("<IId")  # timecode, timecode_sub, timestamp [s]
_SUFFIX_TICKS = struct.Struct("<QQQ")  # mid-exposure, data received, transmit [host ticks]
_SUFFIX_PTP = struct.Struct("<II")  # PTP seconds, PTP fraction
_SUFFIX_END = struct.Struct("<hi")  # frame params, end of data (0)
_SERVERINFO_V2 = struct.Struct("<256s4B4B")
_SERVERINFO_V3_EXTRA = struct.Struct("<QHB4B")


@dataclass(frozen=True)
class RigidBody:
    """One rigid-body record of a frame, as streamed (scene units, world frame {W})."""

    id: int
    position: tuple[float, float, float]
    """Pivot position in {W} [scene units]."""
    quaternion: tuple[float, float, float, float]
    """Orientation R_WB as a quaternion in wire order x, y, z, w."""
    mean_error: float
    """Mean marker error [scene units]."""
    params: int

    @property
    def tracking_valid(self) -> bool:
        """Bit 0 of ``params``: Motive tracked the body in this frame."""
        return bool(self.params & 0x01)


@dataclass(frozen=True)
class Frame:
    """A parsed FRAMEOFDATA: the rigid bodies, the suffix and how many items of each skipped section it had."""

    frame_number: int
    rigid_bodies: tuple[RigidBody, ...]
    timecode: int
    timecode_sub: int
    timestamp_s: float
    mid_exposure_ticks: int
    data_received_ticks: int
    transmit_ticks: int
    ptp_sec: int | None
    ptp_frac: int | None
    params: int
    n_marker_sets: int = 0
    n_legacy_markers: int = 0
    n_skeletons: int = 0
    n_assets: int = 0
    n_labeled_markers: int = 0
    n_force_plates: int = 0
    n_devices: int = 0

    def rigid_body(self, body_id: int) -> RigidBody | None:
        """The top-level rigid body with this id, or None (skeleton bones and asset bodies excluded)."""
        for rb in self.rigid_bodies:
            if rb.id == body_id:
                return rb
        return None


@dataclass(frozen=True)
class ServerInfo:
    """SERVERINFO: the application, its NatNet stream version and (3.0+) the connection settings."""

    app_name: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    clock_frequency_hz: int | None = None
    """HighResClockFrequency [ticks/s] of the suffix's tick stamps (3.0+)."""
    data_port: int | None = None
    is_multicast: bool | None = None
    multicast_group: str | None = None

    @property
    def stream_version(self) -> Version:
        """(major, minor) of the NatNet stream, which selects the FRAMEOFDATA layout."""
        return self.natnet_version[0], self.natnet_version[1]


@dataclass(frozen=True)
class ModelDef:
    """The parts of MODELDEF the driver uses: rigid-body names by id."""

    rigid_bodies: dict[int, str]
    complete: bool
    """False when a pre-4.1 description of a type the parser cannot skip (no byte count) stopped it."""


class _Cursor:
    """Bounds-checked little-endian reads from one payload; every overrun is a ``NatNetError``."""

    __slots__ = ("buf", "end", "pos")

    def __init__(self, buf: bytes) -> None:
        self.buf = buf
        self.pos = 0
        self.end = len(buf)

    @property
    def left(self) -> int:
        return self.end - self.pos

    def skip(self, n: int, what: str) -> None:
        if n < 0 or n > self.end - self.pos:
            raise NatNetError(f"truncated: {what} needs {n} bytes at offset {self.pos}, {self.end - self.pos} left")
        self.pos += n

    def unpack(self, st: struct.Struct, what: str) -> tuple:
        p = self.pos
        self.skip(st.size, what)
        return st.unpack_from(self.buf, p)

    def i32(self, what: str) -> int:
        return self.unpack(_I32, what)[0]

    def count(self, what: str, min_item_bytes: int) -> int:
        n = self.i32(f"{what} count")
        if n < 0:
            raise NatNetError(f"{what} count {n} is negative")
        if n * min_item_bytes > self.left:
            raise NatNetError(f"oversized: {n} {what} need >= {n * min_item_bytes} bytes, {self.left} left")
        return n

    def cstring(self, what: str) -> str:
        i = self.buf.find(b"\0", self.pos)
        if i < 0:
            raise NatNetError(f"truncated: {what} has no NUL terminator (offset {self.pos})")
        s = self.buf[self.pos : i].decode("utf-8", "replace")
        self.pos = i + 1
        return s


def _check_version(version: Sequence[int]) -> Version:
    if len(version) < 2:
        raise NatNetError(f"stream version {tuple(version)} needs (major, minor)")
    major, minor = int(version[0]), int(version[1])
    if major not in (3, 4) or minor < 0:
        raise NatNetError(f"unsupported NatNet stream version {major}.{minor} (3.0 to 4.x are)")
    return major, minor


def pack_message(message_id: int, payload: bytes = b"") -> bytes:
    """A NatNet datagram: ``u16 message_id``, ``u16 n_data_bytes`` (payload only), then the payload."""
    if not 0 <= message_id <= 0xFFFF or len(payload) > 0xFFFF:
        raise NatNetError(f"message {message_id} with {len(payload)} payload bytes does not fit the header")
    return _HEADER.pack(message_id, len(payload)) + payload


def parse_message(datagram: bytes | bytearray | memoryview) -> tuple[int, bytes]:
    """Split a datagram into (message id, payload), checking the header's length.

    Parameters
    ----------
    datagram : bytes
        One UDP datagram as received.

    Returns
    -------
    message_id : int
    payload : bytes
        Exactly ``n_data_bytes`` bytes.

    Raises
    ------
    NatNetError
        Shorter than the header, shorter than the header says (truncated) or longer (oversized).
    """
    data = bytes(datagram)
    if len(data) < _HEADER.size:
        raise NatNetError(f"truncated: {len(data)}-byte datagram is shorter than the 4-byte header")
    if len(data) > MAX_PACKET_SIZE:
        raise NatNetError(f"oversized: {len(data)}-byte datagram exceeds {MAX_PACKET_SIZE} bytes")
    message_id, n = _HEADER.unpack_from(data)
    if len(data) - 4 < n:
        raise NatNetError(f"truncated: header says {n} payload bytes, the datagram has {len(data) - 4}")
    if len(data) - 4 > n:
        raise NatNetError(f"oversized: header says {n} payload bytes, the datagram has {len(data) - 4}")
    return message_id, data[4:]


def parse_server_info(payload: bytes) -> ServerInfo:
    """Parse a SERVERINFO payload (264 bytes before 3.0, 279 bytes from 3.0 on).

    Raises
    ------
    NatNetError
        Any other length.
    """
    if len(payload) not in (SERVERINFO_SIZE_V2, SERVERINFO_SIZE_V3):
        raise NatNetError(
            f"SERVERINFO has {len(payload)} bytes, expected {SERVERINFO_SIZE_V3} (3.0+) or {SERVERINFO_SIZE_V2}"
        )
    raw, a0, a1, a2, a3, n0, n1, n2, n3 = _SERVERINFO_V2.unpack_from(payload)
    name = raw.split(b"\0", 1)[0].decode("utf-8", "replace")
    app, nn = (a0, a1, a2, a3), (n0, n1, n2, n3)
    if len(payload) == SERVERINFO_SIZE_V2:
        return ServerInfo(name, app, nn)
    freq, port, mc, g0, g1, g2, g3 = _SERVERINFO_V3_EXTRA.unpack_from(payload, _SERVERINFO_V2.size)
    return ServerInfo(name, app, nn, freq, port, bool(mc), f"{g0}.{g1}.{g2}.{g3}")


def _section(cur: _Cursor, what: str, min_item: int, sized: bool) -> tuple[int, int, int]:
    """Read a section's count and (4.1+) byte count; returns (count, start offset, byte count or -1)."""
    n = cur.i32(f"{what} count")
    sz = -1
    if sized:
        sz = cur.i32(f"{what} byte count")
        if sz < 0 or sz > cur.left:
            raise NatNetError(f"oversized: {what} byte count {sz} with {cur.left} bytes left")
    if n < 0:
        raise NatNetError(f"{what} count {n} is negative")
    if n * min_item > cur.left:
        raise NatNetError(f"oversized: {n} {what} need >= {n * min_item} bytes, {cur.left} left")
    return n, cur.pos, sz


def _end_section(cur: _Cursor, what: str, start: int, sz: int, check: bool) -> None:
    if check and sz >= 0 and cur.pos - start != sz:
        raise NatNetError(f"{what} byte count says {sz}, its items take {cur.pos - start}")


def _rigid_body(cur: _Cursor) -> RigidBody:
    i, x, y, z, qx, qy, qz, qw, err, params = cur.unpack(_RIGID_BODY, "rigid body")
    return RigidBody(i, (x, y, z), (qx, qy, qz, qw), err, params)


def _channels(cur: _Cursor, what: str) -> None:
    cur.skip(4, f"{what} id")
    for _ in range(cur.count(f"{what} channel", 4)):
        cur.skip(4 * cur.count(f"{what} channel frame", 4), f"{what} channel frames")


def parse_frame(payload: bytes, version: Sequence[int], *, check_sizes: bool = True) -> Frame:
    """Parse a FRAMEOFDATA payload (header removed) in the layout of ``version``.

    Parameters
    ----------
    payload : bytes
        The message payload, e.g. from ``parse_message``.
    version : (int, int)
        NatNet stream version (major, minor) from SERVERINFO; 3.0 to 4.x.  From 4.1 on every section
        count is followed by an ``int32`` byte count and the asset section exists.
    check_sizes : bool
        4.1+: require each section's byte count to equal the bytes its items take (a consistency check
        beyond the SDK sample, which reads and ignores them).

    Returns
    -------
    Frame
        Top-level rigid bodies in scene units, the suffix, and the item counts of the skipped sections.

    Raises
    ------
    NatNetError
        Truncated, oversized (counts that cannot fit, trailing bytes), a byte count that disagrees,
        ``end_of_data`` not 0, or an unsupported version.

    Notes
    -----
    A 4.0 suffix is read without the PTP stamps (protocols.md: 4.1+), but if exactly 8 more bytes are
    left the PTP stamps are taken as present, since the SDK's Python sample reads them for every 4.x.
    """
    major, minor = _check_version(version)
    v41 = (major, minor) >= (4, 1)
    data = bytes(payload)
    cur = _Cursor(data)
    frame_number = cur.i32("frame number")

    n_sets, start, sz = _section(cur, "marker set", 5, v41)
    for _ in range(n_sets):
        cur.cstring("marker set name")
        cur.skip(12 * cur.count("marker set marker", 12), "marker set markers")
    _end_section(cur, "marker sets", start, sz, check_sizes)

    n_legacy, start, sz = _section(cur, "legacy marker", 12, v41)
    cur.skip(12 * n_legacy, "legacy markers")
    _end_section(cur, "legacy markers", start, sz, check_sizes)

    n_rb, start, sz = _section(cur, "rigid body", _RIGID_BODY.size, v41)
    bodies = tuple(_rigid_body(cur) for _ in range(n_rb))
    _end_section(cur, "rigid bodies", start, sz, check_sizes)

    n_skel, start, sz = _section(cur, "skeleton", 8, v41)
    for _ in range(n_skel):
        cur.skip(4, "skeleton id")
        cur.skip(_RIGID_BODY.size * cur.count("skeleton rigid body", _RIGID_BODY.size), "skeleton rigid bodies")
    _end_section(cur, "skeletons", start, sz, check_sizes)

    n_assets = 0
    if v41:
        n_assets, start, sz = _section(cur, "asset", 12, v41)
        for _ in range(n_assets):
            cur.skip(4, "asset id")
            cur.skip(_RIGID_BODY.size * cur.count("asset rigid body", _RIGID_BODY.size), "asset rigid bodies")
            cur.skip(_MARKER.size * cur.count("asset marker", _MARKER.size), "asset markers")
        _end_section(cur, "assets", start, sz, check_sizes)

    n_labeled, start, sz = _section(cur, "labeled marker", _MARKER.size, v41)
    cur.skip(_MARKER.size * n_labeled, "labeled markers")
    _end_section(cur, "labeled markers", start, sz, check_sizes)

    n_plates, start, sz = _section(cur, "force plate", 8, v41)
    for _ in range(n_plates):
        _channels(cur, "force plate")
    _end_section(cur, "force plates", start, sz, check_sizes)

    n_devices, start, sz = _section(cur, "device", 8, v41)
    for _ in range(n_devices):
        _channels(cur, "device")
    _end_section(cur, "devices", start, sz, check_sizes)

    timecode, timecode_sub, timestamp = cur.unpack(_SUFFIX_TIME, "suffix timecode and timestamp")
    mid, received, transmit = cur.unpack(_SUFFIX_TICKS, "suffix tick stamps")
    ptp_sec = ptp_frac = None
    if v41 or (major == 4 and cur.left == _SUFFIX_PTP.size + _SUFFIX_END.size):
        ptp_sec, ptp_frac = cur.unpack(_SUFFIX_PTP, "suffix PTP stamps")
    params, end = cur.unpack(_SUFFIX_END, "suffix params and end of data")
    if end != 0:
        raise NatNetError(f"end_of_data is {end}, not 0")
    if cur.left:
        raise NatNetError(f"oversized: {cur.left} bytes after end_of_data")
    if not math.isfinite(timestamp):
        raise NatNetError(f"frame timestamp {timestamp} is not finite")
    return Frame(
        frame_number,
        bodies,
        timecode,
        timecode_sub,
        timestamp,
        mid,
        received,
        transmit,
        ptp_sec,
        ptp_frac,
        params,
        n_sets,
        n_legacy,
        n_skel,
        n_assets,
        n_labeled,
        n_plates,
        n_devices,
    )


def _rigid_body_description(cur: _Cursor, major: int, out: dict[int, str]) -> None:
    name = cur.cstring("rigid body name")
    body_id = cur.i32("rigid body id")
    cur.skip(4 + 12, "rigid body parent and offset")
    m = cur.count("rigid body marker", 16)
    cur.skip(16 * m, "rigid body marker offsets and labels")
    if major >= 4:
        for _ in range(m):
            cur.cstring("rigid body marker name")
    out[body_id] = name


def parse_modeldef(payload: bytes, version: Sequence[int], *, check_sizes: bool = True) -> ModelDef:
    """Read the rigid-body names (by id) of a MODELDEF payload.

    Marker sets, rigid bodies, skeletons and cameras are parsed; other descriptions are skipped by their
    4.1+ byte count, while before 4.1 they end the parse (``complete=False``).

    Raises
    ------
    NatNetError
        Truncated or inconsistent descriptions, or an unsupported version.
    """
    major, minor = _check_version(version)
    v41 = (major, minor) >= (4, 1)
    cur = _Cursor(bytes(payload))
    names: dict[int, str] = {}
    for _ in range(cur.count("dataset", 4)):
        kind = cur.i32("dataset type")
        sz = cur.i32("dataset byte count") if v41 else -1
        if v41 and not 0 <= sz <= cur.left:
            raise NatNetError(f"oversized: dataset byte count {sz} with {cur.left} bytes left")
        start = cur.pos
        if kind == 0:
            cur.cstring("marker set name")
            for _ in range(cur.count("marker set marker", 1)):
                cur.cstring("marker name")
        elif kind == 1:
            _rigid_body_description(cur, major, names)
        elif kind == 2:
            cur.cstring("skeleton name")
            cur.skip(4, "skeleton id")
            for _ in range(cur.count("skeleton bone", 25)):
                _rigid_body_description(cur, major, {})
        elif kind == 5:
            cur.cstring("camera name")
            cur.skip(28, "camera pose")
        elif v41:
            cur.skip(sz, f"dataset of type {kind}")
        else:
            return ModelDef(names, complete=False)
        _end_section(cur, f"dataset of type {kind}", start, sz, check_sizes)
    if cur.left:
        raise NatNetError(f"oversized: {cur.left} bytes after the last dataset")
    return ModelDef(names, complete=True)


def connect_payload(version: Sequence[int] = CONNECT_SDK_VERSION) -> bytes:
    """The 270-byte NAT_CONNECT payload of the SDK 4.x client: "Ping" zero-padded, version in bytes 265-268."""
    buf = bytearray(270)
    buf[0:4] = b"Ping"
    buf[265:269] = bytes(int(v) & 0xFF for v in tuple(version)[:4]).ljust(4, b"\0")
    return bytes(buf)


# --------------------------------------------------------------------------------------------------------
# Pose conversion


def quaternion_to_matrix(q_xyzw: Sequence[float]) -> Array:
    """Rotation matrix of a quaternion in wire order (x, y, z, w), normalised first.

    Raises
    ------
    ValueError
        Not finite, or a norm not within 1 % of 1 (not a rotation as streamed).
    """
    x, y, z, w = (float(v) for v in q_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not (math.isfinite(n) and abs(n - 1.0) < 1e-2):
        raise ValueError(f"quaternion {q_xyzw} has norm {n}, not 1")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def platform_rotation(theta: float, psi: float) -> Array:
    """R = Ry(theta) Rz(psi) of the mobile platform in {F} (kinematics.md §2.2), angles in rad."""
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return np.array([[ct * cp, -ct * sp, st], [sp, cp, 0.0], [-st * cp, st * sp, ct]])


@dataclass(frozen=True)
class PlatformPose:
    """The platform pose from one rigid-body record, with the residuals of the planar model."""

    y: Array
    """(xm, zm, theta, psi) [m, m, rad, rad]."""
    om_f_m: Array
    """Om in {F} [m]; its y component is ``residual_y_m``."""
    r_fm: Array
    """R_FM, shape (3, 3)."""
    residual_y_m: float
    """y coordinate of Om in {F} [m] (0 on the ideal robot)."""
    residual_rotation_rad: float
    """Angle of Ry(theta) Rz(psi)^T R_FM [rad]: the rotation outside the robot's 2-DOF family."""


def _rotation(value: ArrayLike, name: str) -> Array:
    r = np.asarray(value, dtype=float)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise NatNetConfigError(f"{name} must be a finite 3x3 rotation matrix")
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0.0:
        raise NatNetConfigError(f"{name} must be a proper rotation (orthonormal within 1e-6, det +1)")
    return r


def _vector3(value: ArrayLike, name: str) -> Array:
    v = np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise NatNetConfigError(f"{name} must be 3 finite numbers [m]")
    return v


@dataclass(frozen=True)
class MocapTransform:
    """Rigid-body pose in the mocap world {W} -> platform pose y (module docstring for the equations).

    Attributes
    ----------
    r_fw : (3, 3) ndarray
        Rotation of {W} in {F}: p_F = r_fw (s p_W) + t_fw_m.
    t_fw_m : (3,) ndarray
        Origin of {W} in {F} [m].
    units_to_m : float
        s, metres per scene unit (1.0: Motive streams metres by default).
    r_mb : (3, 3) ndarray
        Orientation of the rigid body frame {B} in {M}.
    pivot_to_om_m : (3,) ndarray
        d_M, from the rigid body's pivot to Om, in {M} [m].
    """

    r_fw: Array = field(default_factory=lambda: np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]))
    t_fw_m: Array = field(default_factory=lambda: np.zeros(3))
    units_to_m: float = 1.0
    r_mb: Array = field(default_factory=lambda: np.eye(3))
    pivot_to_om_m: Array = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "r_fw", _rotation(self.r_fw, "world_to_fixed_rotation"))
        object.__setattr__(self, "t_fw_m", _vector3(self.t_fw_m, "world_to_fixed_translation_m"))
        object.__setattr__(self, "r_mb", _rotation(self.r_mb, "body_in_mobile_rotation"))
        object.__setattr__(self, "pivot_to_om_m", _vector3(self.pivot_to_om_m, "pivot_to_om_m"))
        u = self.units_to_m
        if not (isinstance(u, int | float) and not isinstance(u, bool) and u > 0 and math.isfinite(u)):
            raise NatNetConfigError("units_to_m must be a positive scale in m per scene unit")

    def convert(self, position: Sequence[float], quaternion_xyzw: Sequence[float]) -> PlatformPose:
        """The platform pose of a rigid body at ``position`` [scene units] with ``quaternion_xyzw`` in {W}.

        Raises
        ------
        ValueError
            A non-finite position or a quaternion that is not a unit quaternion.
        """
        p_w = np.asarray(position, dtype=float)
        if p_w.shape != (3,) or not np.all(np.isfinite(p_w)):
            raise ValueError(f"rigid body position {position} is not 3 finite numbers")
        r_fm = self.r_fw @ quaternion_to_matrix(quaternion_xyzw) @ self.r_mb.T
        om = self.r_fw @ (self.units_to_m * p_w) + self.t_fw_m + r_fm @ self.pivot_to_om_m
        theta = math.atan2(r_fm[0, 2], r_fm[2, 2])
        psi = math.atan2(r_fm[1, 0], r_fm[1, 1])
        e = platform_rotation(theta, psi).T @ r_fm
        s = 0.5 * math.sqrt((e[2, 1] - e[1, 2]) ** 2 + (e[0, 2] - e[2, 0]) ** 2 + (e[1, 0] - e[0, 1]) ** 2)
        residual = math.atan2(s, 0.5 * (e[0, 0] + e[1, 1] + e[2, 2] - 1.0))
        y = np.array([om[0], om[2], theta, psi])
        return PlatformPose(y, om, r_fm, float(om[1]), residual)


# --------------------------------------------------------------------------------------------------------
# Configuration


Y_UP_TO_F: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0))
"""Default R_FW: Motive's default Y-up world to {F} z-up, (x, y, z)_W -> (x, -z, y)_F (+90 deg about x)."""
IDENTITY3: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _floats(value: object, name: str) -> Array:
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
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not (ok and value > 0 and math.isfinite(value)):  # type: ignore[operator,arg-type]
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
            r = _rotation(_floats(getattr(self, name), name), name)
            object.__setattr__(self, name, tuple(tuple(float(v) for v in row) for row in r))
        for name in ("world_to_fixed_translation_m", "pivot_to_om_m"):
            v = _vector3(_floats(getattr(self, name), name), name)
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
            self.world_to_fixed_rotation,  # type: ignore[arg-type]
            self.world_to_fixed_translation_m,  # type: ignore[arg-type]
            self.units_to_m,
            self.body_in_mobile_rotation,  # type: ignore[arg-type]
            self.pivot_to_om_m,  # type: ignore[arg-type]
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
    FRAMEOFDATA on either socket replaces the latest sample; ``read_pose`` only reads it.

    Use as a context manager: ``with NatNetClient(cfg) as mocap: sample = mocap.read_pose()``.
    """

    def __init__(self, config: NatNetConfig | None = None) -> None:
        self.config = config or NatNetConfig()
        self._transform = self.config.transform
        self._latest: tuple[PoseSample, PoseDiagnostics | None] = (_NO_SAMPLE, None)  # replaced whole, atomically
        self._server_info: ServerInfo | None = None
        self._rigid_body_names: dict[int, str] = {}
        self._counts = dict.fromkeys(("received", "frames", "malformed", "dropped", "absent", "lost", "errors"), 0)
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
            sel.register(s, selectors.EVENT_READ)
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
                    self._drain(key.fileobj)  # type: ignore[arg-type]
        finally:
            sel.close()

    def _drain(self, sock: socket.socket) -> None:
        for _ in range(_DRAIN_MAX):
            try:
                datagram, _ = sock.recvfrom(MAX_PACKET_SIZE + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:  # e.g. ICMP port unreachable reported on the command socket
                self._last_error = f"receive failed: {e}"
                return
            t = time.monotonic()
            self._counts["received"] += 1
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
