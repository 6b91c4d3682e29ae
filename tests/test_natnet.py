"""The NatNet driver: parser (sizes, round trips, truncation, fuzzing), pose conversion, configuration,
and live loopback runs against the simulated server of ``tests.natnet_server``."""

from __future__ import annotations

import math
import socket
import struct
import time
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from controlcore.interfaces import PoseSource
from controlcore.kinematics import LAB_START_POSE
from drivers.natnet import (
    NAT_FRAMEOFDATA,
    Y_UP_TO_F,
    MocapTransform,
    NatNetClient,
    NatNetConfig,
    NatNetConfigError,
    NatNetError,
    NatNetSocketError,
    connect_payload,
    pack_message,
    parse_frame,
    parse_message,
    parse_modeldef,
    parse_server_info,
    platform_rotation,
    quaternion_to_matrix,
)
from tests.natnet_server import (
    MALFORMED_KINDS,
    Body,
    Extras,
    SimNatNetServer,
    Suffix,
    frame_payload,
    malformed_datagram,
    mocap_pose_from_platform,
    modeldef_payload,
    pack,
    server_info_payload,
)

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]
ONE_BODY = [Body(1, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0, 1.0))]

# A non-trivial installation: the Y-up world yawed 30 deg about z_F and shifted, a body mounted 10/-20/40 deg
# off {M} with its pivot 0.16 m above Om (cf. the lab's rdm_m = (0, 0, -0.1605)).
R_FW = Rotation.from_euler("z", 30, degrees=True).as_matrix() @ np.array(Y_UP_TO_F)
T_FW = (0.45, -1.20, 0.05)
R_MB = Rotation.from_euler("xyz", [10, -20, 40], degrees=True).as_matrix()
D_M = (0.02, -0.03, -0.16)
POSES = [
    tuple(LAB_START_POSE),
    (0.0166, 0.7076, 0.150447, 0.316777),  # T1 end
    (0.0488, 0.7291, 0.0726, -0.024),  # T2
    (-0.08, 0.58, -0.45, 1.2),
    (0.0, 0.65, 1.3, -3.0),
]


def installation(**overrides) -> dict:
    kw = dict(
        world_to_fixed_rotation=R_FW,
        world_to_fixed_translation_m=T_FW,
        body_in_mobile_rotation=R_MB,
        pivot_to_om_m=D_M,
    )
    return kw | overrides


def body_for(y, body_id: int = 1, params: int = 1, units_to_m: float = 1.0) -> Body:
    kw = installation()
    pos, q = mocap_pose_from_platform(y, kw["world_to_fixed_rotation"], T_FW, units_to_m, R_MB, D_M)
    return Body(body_id, pos, q, params=params)


def poll(pred: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.002)
    return pred()


# ------------------------------------------------------------------------------------------------------
# Parser


@pytest.mark.parametrize("version", VERSIONS)
def test_one_rigid_body_frame_has_the_sizes_of_protocols_md(version):
    payload = frame_payload(version, 1, ONE_BODY)
    expected = 160 if version >= (4, 1) else 116
    assert len(payload) == expected
    assert len(pack(NAT_FRAMEOFDATA, payload)) == expected + 4
    assert len(pack_message(NAT_FRAMEOFDATA, payload)) == expected + 4


@pytest.mark.parametrize("version", VERSIONS)
def test_frame_round_trip_skips_every_other_section(version):
    bodies = [
        Body(3, (1.5, -2.25, 0.125), (0.5, -0.5, 0.5, 0.5), 2.5e-4, 0x01),
        Body(1, (0.1, 0.2, 0.3), (0.0, 0.6, 0.0, 0.8), 1.0e-4, 0x00),
        Body(-7, (-1.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), 0.0, 0x03),
    ]
    suffix = Suffix(11, 22, 1234.5678, 10**12, 10**12 + 5, 10**12 + 9, 1_700_000_000, 123456, 0x02)
    message_id, payload = parse_message(
        pack(NAT_FRAMEOFDATA, frame_payload(version, 4242, bodies, Extras.busy(), suffix))
    )
    assert message_id == NAT_FRAMEOFDATA
    f = parse_frame(payload, version)
    assert f.frame_number == 4242
    assert [b.id for b in f.rigid_bodies] == [3, 1, -7]
    for got, sent in zip(f.rigid_bodies, bodies, strict=True):
        np.testing.assert_array_equal(got.position, np.float32(sent.position))
        np.testing.assert_array_equal(got.quaternion, np.float32(sent.quaternion))
        assert got.mean_error == np.float32(sent.mean_error) and got.params == sent.params
    assert [b.tracking_valid for b in f.rigid_bodies] == [True, False, True]
    assert f.rigid_body(1) is f.rigid_bodies[1] and f.rigid_body(99) is None
    assert (f.timecode, f.timecode_sub, f.timestamp_s, f.params) == (11, 22, 1234.5678, 0x02)
    assert (f.mid_exposure_ticks, f.data_received_ticks, f.transmit_ticks) == (10**12, 10**12 + 5, 10**12 + 9)
    v41 = version >= (4, 1)
    assert (f.ptp_sec, f.ptp_frac) == ((1_700_000_000, 123456) if v41 else (None, None))
    counts = (f.n_marker_sets, f.n_legacy_markers, f.n_skeletons, f.n_assets, f.n_labeled_markers)
    assert counts == (3, 3, 2, 1 if v41 else 0, 5)
    assert (f.n_force_plates, f.n_devices) == (2, 1)


@pytest.mark.parametrize("version", VERSIONS)
def test_every_truncation_raises_natnet_error(version):
    payload = frame_payload(version, 9, ONE_BODY + [Body(2, (1, 2, 3), (0, 0, 0, 1))], Extras.busy())
    datagram = pack(NAT_FRAMEOFDATA, payload)
    for n in range(len(datagram)):
        with pytest.raises(NatNetError):
            parse_message(datagram[:n])
    for n in range(len(payload)):  # the header rewritten to match: the frame parser must notice
        _, cut = parse_message(pack(NAT_FRAMEOFDATA, payload[:n]))
        with pytest.raises(NatNetError):
            parse_frame(cut, version)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("kind", MALFORMED_KINDS)
def test_malformed_datagrams_raise_natnet_error(version, kind):
    with pytest.raises(NatNetError):
        _, payload = parse_message(malformed_datagram(kind, version, ONE_BODY))
        parse_frame(payload, version)


def test_oversized_and_header_mismatch():
    payload = frame_payload((4, 1), 1, ONE_BODY)
    with pytest.raises(NatNetError, match="oversized"):
        parse_message(pack(NAT_FRAMEOFDATA, payload) + b"\0")
    with pytest.raises(NatNetError, match="oversized"):
        parse_frame(payload + b"\0\0", (4, 1))
    with pytest.raises(NatNetError, match="truncated"):
        parse_message(struct.pack("<HH", NAT_FRAMEOFDATA, 500) + payload)
    with pytest.raises(NatNetError, match="exceeds"):
        parse_message(b"\0" * 100_001)


def test_section_byte_counts_checked_from_4_1_unless_disabled():
    payload = bytearray(frame_payload((4, 1), 1, ONE_BODY))
    struct.pack_into("<i", payload, 4 + 8 + 8 + 4, 40)  # rigid-body byte count: 40 instead of 38
    with pytest.raises(NatNetError, match="byte count"):
        parse_frame(bytes(payload), (4, 1))
    assert parse_frame(bytes(payload), (4, 1), check_sizes=False).rigid_bodies[0].id == 1


def test_version_handling():
    payload = frame_payload((3, 1), 1, ONE_BODY)
    for bad in [(2, 9), (5, 0), (3,)]:
        with pytest.raises(NatNetError):
            parse_frame(payload, bad)
    with pytest.raises(NatNetError):  # a 3.x frame read as 4.1 fails rather than misparsing
        parse_frame(payload, (4, 1))
    with_ptp = frame_payload((4, 0), 1, ONE_BODY, suffix=Suffix(ptp_sec=77, ptp_frac=5), ptp_in_40=True)
    assert len(with_ptp) == 124
    assert parse_frame(with_ptp, (4, 0)).ptp_sec == 77  # 4.0 with the SDK-sample PTP stamps


def test_server_info_and_modeldef():
    info = parse_server_info(server_info_payload((4, 1), "Motive", (3, 1, 2, 0), 10_000_000, 1511, True))
    assert len(server_info_payload((4, 1))) == 279
    assert (info.app_name, info.app_version, info.natnet_version) == ("Motive", (3, 1, 2, 0), (4, 1, 0, 0))
    assert (info.clock_frequency_hz, info.data_port, info.is_multicast) == (10_000_000, 1511, True)
    assert info.multicast_group == "239.255.42.99" and info.stream_version == (4, 1)
    old = parse_server_info(server_info_payload((2, 10))[:264])
    assert old.natnet_version == (2, 10, 0, 0) and old.clock_frequency_hz is None
    with pytest.raises(NatNetError):
        parse_server_info(server_info_payload((4, 1))[:278])
    for version in VERSIONS:
        md = parse_modeldef(modeldef_payload(version, {1: "platform", 4: "femur"}), version)
        assert md.rigid_bodies == {1: "platform", 4: "femur"} and md.complete
    stops = struct.pack("<ii", 1, 3) + b"\0" * 40  # a pre-4.1 force plate cannot be skipped
    assert not parse_modeldef(stops, (3, 1)).complete
    skipped = struct.pack("<iii", 2, 3, 5) + b"abcde" + modeldef_payload((4, 1), {2: "x"})[4:]
    assert parse_modeldef(skipped, (4, 1)).rigid_bodies == {2: "x"}
    ping = connect_payload()
    assert len(ping) == 270 and ping[:5] == b"Ping\0" and ping[265:269] == bytes((4, 1, 0, 0))


VALID_PACKETS = [pack(NAT_FRAMEOFDATA, frame_payload(v, 3, ONE_BODY, Extras.busy())) for v in VERSIONS]


def _parse_any(datagram: bytes, version) -> None:
    try:
        _, payload = parse_message(datagram)
        parse_frame(payload, version)
    except NatNetError:
        pass
    for parse in (parse_frame, parse_modeldef):
        try:
            parse(datagram, version)
        except NatNetError:
            pass
    try:
        parse_server_info(datagram)
    except NatNetError:
        pass


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=600), version=st.sampled_from(VERSIONS))
def test_random_garbage_raises_only_natnet_error(data, version):
    _parse_any(data, version)
    _parse_any(pack(NAT_FRAMEOFDATA, data), version)


@settings(max_examples=300, deadline=None)
@given(
    which=st.integers(0, len(VALID_PACKETS) - 1),
    edits=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1, max_size=6),
    version=st.sampled_from(VERSIONS),
)
def test_corrupted_valid_packets_raise_only_natnet_error(which, edits, version):
    data = bytearray(VALID_PACKETS[which])
    for pos, value in edits:
        data[pos % len(data)] = value
    _parse_any(bytes(data), version)


# ------------------------------------------------------------------------------------------------------
# Pose conversion


def test_quaternion_convention_matches_scipy_xyzw():
    rng = np.random.default_rng(7)
    for q in Rotation.random(20, random_state=rng):
        np.testing.assert_allclose(quaternion_to_matrix(q.as_quat()), q.as_matrix(), atol=1e-12)
    with pytest.raises(ValueError):
        quaternion_to_matrix((0.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(platform_rotation(0.3, -0.2), Rotation.from_euler("YZ", [0.3, -0.2]).as_matrix())


def test_default_mapping_takes_motive_y_up_to_f_z_up():
    t = MocapTransform()
    np.testing.assert_array_equal(t.r_fw @ [0, 1, 0], [0, 0, 1])  # world up -> z_F
    np.testing.assert_array_equal(t.r_fw @ [1, 0, 0], [1, 0, 0])
    np.testing.assert_array_equal(t.r_fw @ [0, 0, 1], [0, -1, 0])
    # Om 0.64 m above the base and level, as Motive (Y-up) streams it
    pose = t.convert((0.03, 0.64, 0.0), (0.0, 0.0, 0.0, 1.0))
    np.testing.assert_allclose(pose.y, [0.03, 0.64, 0.0, 0.0], atol=1e-15)


@pytest.mark.parametrize("y", POSES)
def test_pose_conversion_recovers_y_in_float64(y):
    cfg = NatNetConfig(**installation())
    b = body_for(y)
    pose = cfg.transform.convert(b.position, b.quaternion)
    np.testing.assert_allclose(pose.y, y, rtol=0, atol=1e-9)
    assert abs(pose.residual_y_m) < 1e-9 and pose.residual_rotation_rad < 1e-9
    np.testing.assert_allclose(pose.r_fm, platform_rotation(y[2], y[3]), atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(
    xm=st.floats(-0.2, 0.2),
    zm=st.floats(0.4, 0.9),
    theta=st.floats(-1.4, 1.4),
    psi=st.floats(-3.1, 3.1),
    mm=st.booleans(),
)
def test_pose_conversion_property(xm, zm, theta, psi, mm):
    scale = 1e-3 if mm else 1.0  # positions streamed in mm with units_to_m = 0.001
    cfg = NatNetConfig(**installation(), units_to_m=scale)
    b = body_for((xm, zm, theta, psi), units_to_m=scale)
    np.testing.assert_allclose(cfg.transform.convert(b.position, b.quaternion).y, [xm, zm, theta, psi], atol=1e-9)


@pytest.mark.parametrize("version", [(3, 1), (4, 1)])
@pytest.mark.parametrize("y", POSES)
def test_pose_through_the_wire_to_float32_precision(version, y):
    cfg = NatNetConfig(**installation())
    payload = frame_payload(version, 1, [body_for(y)])
    rb = parse_frame(parse_message(pack(NAT_FRAMEOFDATA, payload))[1], version).rigid_body(1)
    pose = cfg.transform.convert(rb.position, rb.quaternion)
    np.testing.assert_allclose(pose.y, y, rtol=0, atol=1e-6)  # float32: ~6e-8 relative on metre-sized values


def test_residual_diagnostics():
    t = NatNetConfig(**installation()).transform
    y = LAB_START_POSE
    r_fm = Rotation.from_euler("x", 0.01).as_matrix() @ platform_rotation(y[2], y[3])  # 10 mrad roll
    om_f = np.array([y[0], 0.005, y[1]])  # 5 mm off the y = 0 plane
    pivot_f = om_f - r_fm @ np.array(D_M)
    p_w = R_FW.T @ (pivot_f - np.array(T_FW))
    q = Rotation.from_matrix(R_FW.T @ r_fm @ R_MB).as_quat()
    pose = t.convert(p_w, q)
    assert pose.residual_y_m == pytest.approx(0.005, abs=1e-12)
    assert pose.residual_rotation_rad == pytest.approx(0.01, rel=0.05)


# ------------------------------------------------------------------------------------------------------
# Configuration


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("server_address", "localhost"),
        ("local_address", "1.2.3"),
        ("multicast_group", "10.0.0.1"),
        ("command_port", 0),
        ("data_port", 70000),
        ("data_port", True),
        ("use_multicast", "yes"),
        ("rigid_body_id", 2**31),
        ("rigid_body_id", "1"),
        ("world_to_fixed_rotation", ((1, 0, 0), (0, 1, 0), (0, 0, 2))),
        ("world_to_fixed_rotation", ((1, 0, 0), (0, 1, 0), (0, 0, -1))),
        ("body_in_mobile_rotation", ((1, 0), (0, 1))),
        ("body_in_mobile_rotation", "eye"),
        ("world_to_fixed_translation_m", (0.0, 0.0)),
        ("pivot_to_om_m", (math.nan, 0.0, 0.0)),
        ("units_to_m", 0.0),
        ("units_to_m", math.inf),
        ("stream_version", (2, 6)),
        ("stale_after_s", 0.0),
        ("keepalive_period_s", -1.0),
        ("connect_retry_s", math.inf),
    ],
)
def test_config_rejects_bad_fields_naming_them(field, value):
    with pytest.raises(NatNetConfigError, match=field):
        NatNetConfig(**{field: value})


def test_config_defaults_and_normalisation():
    c = NatNetConfig(world_to_fixed_rotation=np.eye(3), stream_version=[4, 1])
    assert (c.multicast_group, c.command_port, c.data_port, c.use_multicast) == ("239.255.42.99", 1510, 1511, True)
    assert c.world_to_fixed_rotation == ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    assert c.stream_version == (4, 1)
    assert NatNetConfig().world_to_fixed_rotation == Y_UP_TO_F
    assert isinstance(NatNetClient(c), PoseSource)


# ------------------------------------------------------------------------------------------------------
# Live loopback


@pytest.fixture
def server(request):
    version = getattr(request, "param", (4, 1))
    with SimNatNetServer(version=version, body_names={1: "platform", 3: "other"}) as srv:
        yield srv


def unicast(srv: SimNatNetServer, **kw) -> NatNetConfig:
    base = dict(
        server_address="127.0.0.1",
        local_address="127.0.0.1",
        command_port=srv.command_address[1],
        data_port=0,
        use_multicast=False,
        keepalive_period_s=0.1,
        connect_retry_s=0.1,
    )
    return NatNetConfig(**(base | installation() | kw))


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_read_pose_never_blocks_even_without_a_server():
    cfg = NatNetConfig(
        local_address="127.0.0.1", command_port=free_udp_port(), data_port=0, use_multicast=False, connect_retry_s=0.05
    )
    client = NatNetClient(cfg)
    s = client.read_pose()  # before connect()
    assert not s.valid and np.isnan(s.y).all() and s.t_s == -math.inf
    with client:
        durations = []
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            t0 = time.perf_counter()
            s = client.read_pose()
            durations.append(time.perf_counter() - t0)
        assert not s.valid and np.isnan(s.y).all()
        assert client.server_info is None and not client.wait_for_server(0.01)
    d = np.sort(durations)
    assert len(d) > 100
    # an attribute read: no lock, no socket; the rare outlier is the OS preempting the test itself
    assert np.median(d) < 1e-4 and d[int(0.99 * len(d))] < 1e-3, f"p99 {d[int(0.99 * len(d))] * 1e3:.3f} ms"


def test_handshake_keepalive_modeldef_and_disconnect(server):
    with NatNetClient(unicast(server)) as client:
        assert client.wait_for_server(2.0)
        assert client.server_info.natnet_version == (4, 1, 0, 0) and client.stream_version == (4, 1)
        assert poll(lambda: client.rigid_body_names == {1: "platform", 3: "other"})
        assert poll(lambda: server.keepalives >= 3)
        assert server.clients == [client.command_address]
        assert client.stats().keepalives_sent >= 3
    assert poll(lambda: server.disconnects == 1)


@pytest.mark.parametrize("server", [(3, 1), (4, 0), (4, 1)], indirect=True)
def test_tracks_a_moving_pose_at_120_hz(server):
    ys = []

    def bodies_at(k: int, t: float) -> list[Body]:
        y0 = np.array(LAB_START_POSE)
        y = y0 + np.array([0.02, 0.03, 0.1, 0.25]) * math.sin(2 * math.pi * 1.5 * t)
        ys.append(y)
        return [body_for(y, 2), body_for(y), body_for(-y, 5)]

    with NatNetClient(unicast(server)) as client:
        assert client.wait_for_server(2.0)
        server.stream(bodies_at, rate_hz=120.0, duration_s=1.0, extras=Extras.busy())
        seen: dict[int, float] = {}
        end = time.monotonic() + 1.5
        while time.monotonic() < end and (not server.sent or len(seen) < len(ys) or len(ys) < 120):
            sample, diag = client.latest()
            if sample.valid and diag.frame_number not in seen:
                seen[diag.frame_number] = sample.t_s
                np.testing.assert_allclose(sample.y, ys[diag.frame_number - 1], atol=1e-6)
                assert diag.latency_s == pytest.approx(0.002)
            time.sleep(0.001)
        server.wait_stream(2.0)
        stats = client.stats()
    sent = {f.frame_number: f.t_send for f in server.sent}
    assert len(sent) == 120
    assert len(seen) >= 60, f"saw {len(seen)} of 120 frames"  # the poller sees most, the client gets all
    latency = np.sort([seen[n] - sent[n] for n in seen])
    assert latency[0] >= 0.0
    assert np.median(latency) < 0.005, f"median receive latency {np.median(latency) * 1e3:.2f} ms"
    assert latency[int(0.9 * len(latency))] < 0.02
    # a receiver thread starved for over 32 frames' time (a loaded host) skips all but the newest 32 of them
    assert stats.frames + stats.skipped == 120 and stats.malformed == stats.errors == stats.absent == 0


def test_ignores_other_ids_and_marks_absent(server):
    with NatNetClient(unicast(server, rigid_body_id=7)) as client:
        assert client.wait_for_server(2.0)
        y = np.array(POSES[1])
        decoys = [body_for(y + 0.05, 3), Body(1, (0, 0, 0), (0, 0, 0, 1))]
        # the busy extras hold a skeleton bone and an asset body with id 1; add id 7 to both
        seven = Body(7, (9.0, 9.0, 9.0), (0.0, 0.0, 0.0, 1.0))
        extras = Extras.busy()
        extras = Extras(**{**extras.__dict__, "skeletons": ((7, (seven,)),), "assets": ((7, (seven,), ()),)})
        server.send_frame([decoys[0], body_for(y, 7), decoys[1]], extras)
        assert poll(lambda: client.read_pose().valid)
        np.testing.assert_allclose(client.read_pose().y, y, atol=1e-6)
        server.send_frame(decoys, extras)
        assert poll(lambda: client.stats().absent == 1)
        sample, diag = client.latest()
        assert not sample.valid and np.isnan(sample.y).all() and diag.status == "absent"


def test_tracking_lost_marks_invalid_then_recovers(server):
    with NatNetClient(unicast(server)) as client:
        assert client.wait_for_server(2.0)
        y = np.array(POSES[0])
        server.send_frame([body_for(y)])
        assert poll(lambda: client.read_pose().valid)
        t_valid = client.read_pose().t_s
        server.send_frame([body_for(y, params=0x00)])
        assert poll(lambda: not client.read_pose().valid)
        sample, diag = client.latest()
        assert np.isnan(sample.y).all() and sample.t_s > t_valid and diag.status == "tracking_lost"
        server.send_frame([Body(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))])  # "valid" with a null quaternion
        assert poll(lambda: client.diagnostics().status == "bad_pose")
        assert not client.read_pose().valid
        server.send_frame([body_for(y, params=0x03)])  # other params bits do not matter
        assert poll(lambda: client.read_pose().valid)
        np.testing.assert_allclose(client.read_pose().y, y, atol=1e-6)
        assert client.stats().lost == 2


def test_survives_malformed_and_truncated_packets(server):
    y = np.array(POSES[2])
    with NatNetClient(unicast(server)) as client:
        assert client.wait_for_server(2.0)
        server.stream(lambda k, t: [body_for(y + 0.001 * k)], rate_hz=120.0, duration_s=0.8, extras=Extras.busy())
        n_bad = 0
        for round_ in range(3):
            for kind in MALFORMED_KINDS:
                server.send_malformed(kind)
                n_bad += 1
            server.send_datagram(pack(NAT_FRAMEOFDATA, frame_payload((3, 1), 10_000 + round_, ONE_BODY)))
            n_bad += 1  # a 3.1 frame on a 4.1 stream
            time.sleep(0.15)
        server.wait_stream(2.0)
        last = server.sent[-1].frame_number
        assert poll(lambda: client.diagnostics().frame_number == last and client.stats().malformed == n_bad)
        stats = client.stats()
        assert stats.errors == 0 and stats.frames == len(server.sent) and stats.last_error
        assert client.read_pose().valid
        np.testing.assert_allclose(client.read_pose().y, y + 0.001 * (last - 1), atol=1e-6)


def test_accepts_frames_on_both_sockets_and_drops_duplicates(server):
    with NatNetClient(unicast(server)) as client:
        assert client.wait_for_server(2.0)
        y = np.array(POSES[1])
        server.send_frame([body_for(y)], to=client.data_address)
        assert poll(lambda: client.read_pose().valid)
        server.extra_targets.append(client.data_address)  # now every frame arrives twice
        for _ in range(5):
            server.send_frame([body_for(y)])
        assert poll(lambda: client.stats().frames == 11)
        assert client.stats().dropped == 5 and client.diagnostics().frame_number == 6
        server.extra_targets.clear()
        server.send_frame([body_for(y)], frame_number=3)  # a late frame is dropped too
        assert poll(lambda: client.stats().dropped == 6)
        server.send_frame([body_for(y)], frame_number=100)  # a gap is fine
        assert poll(lambda: client.diagnostics().frame_number == 100)
        server.send_frame([body_for(-y)], frame_number=1)  # and so is a restart (far back)
        assert poll(lambda: client.diagnostics().frame_number == 1)
        np.testing.assert_allclose(client.read_pose().y, -y, atol=1e-6)


def test_frames_need_a_stream_version():
    with SimNatNetServer(version=(4, 1), answer_connect=False) as srv:
        with NatNetClient(unicast(srv)) as client:
            assert srv.wait_for_client(2.0)
            srv.send_frame([body_for(POSES[0])])
            assert poll(lambda: client.stats().dropped == 1)
            assert not client.read_pose().valid
            assert poll(lambda: srv.connects >= 3)  # CONNECT is retried until SERVERINFO comes
        with NatNetClient(unicast(srv, stream_version=(4, 1))) as client:
            assert poll(lambda: len(srv.clients) == 2)
            srv.send_frame([body_for(POSES[0])])
            assert poll(lambda: client.read_pose().valid)


def test_stale_samples_become_invalid(server):
    with NatNetClient(unicast(server, stale_after_s=0.05)) as client:
        assert client.wait_for_server(2.0)
        server.send_frame([body_for(POSES[0])])
        assert poll(lambda: client.read_pose().valid)
        t = client.read_pose().t_s
        assert poll(lambda: not client.read_pose().valid, 1.0)
        assert client.read_pose().t_s == t


def test_bind_failure_is_a_typed_error():
    cfg = NatNetConfig(local_address="192.0.2.1", use_multicast=False, data_port=0)  # TEST-NET, not local
    client = NatNetClient(cfg)
    with pytest.raises(NatNetSocketError, match=r"bind the NatNet .*192\.0\.2\.1"):
        client.connect()
    assert not client.is_connected and client.command_address is None
    client.close()  # idempotent


def _loopback_multicast_works(group: str) -> str | None:
    """None if a datagram sent to ``group`` through lo with TTL 0 comes back, else the reason it did not."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("", 0))
        rx.setsockopt(
            socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(group) + socket.inet_aton("127.0.0.1")
        )
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        tx.sendto(b"probe", (group, rx.getsockname()[1]))
        rx.settimeout(0.3)
        return None if rx.recv(16) == b"probe" else "probe corrupted"
    except OSError as e:
        return f"{type(e).__name__}: {e}"
    finally:
        rx.close()
        tx.close()


def test_multicast_on_loopback(server):
    group = "239.255.42.99"
    reason = _loopback_multicast_works(group)
    if reason is not None:
        pytest.skip(f"multicast over the loopback interface does not work in this environment ({reason})")
    cfg = unicast(server, use_multicast=True, multicast_group=group)
    with NatNetClient(cfg) as client:
        assert client.wait_for_server(2.0)  # commands still go to server:command_port
        server.enable_multicast(group, client.data_address[1])
        server.stream_to_clients = False  # frames only through the group
        server.send_frame([body_for(POSES[3])])
        assert poll(lambda: client.read_pose().valid)
        np.testing.assert_allclose(client.read_pose().y, POSES[3], atol=1e-6)
        assert client.stats().keepalives_sent == 0
