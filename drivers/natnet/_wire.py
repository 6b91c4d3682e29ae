"""NatNet wire format (shared/spec/protocols.md §1): message ids, errors, and the parser and packer.

Pure functions, no sockets: ``parse_message`` checks the 4-byte header, ``parse_server_info`` reads
SERVERINFO, ``parse_frame`` reads FRAMEOFDATA (stream versions 3.0 to 4.x), ``parse_modeldef`` reads the
rigid-body names of MODELDEF, and ``pack_message``/``connect_payload`` build what the client sends.
Anything malformed, truncated or oversized raises ``NatNetError`` (a ``ValueError``), never ``IndexError``
or ``struct.error``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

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
