"""Net F/T RDT driver: wire format, ordering, mounting, and live runs against a simulated box on loopback.

Live tests poll with deadlines (``wait_until``) and keep generous bounds: they must hold on a loaded
2-core CI machine, each within a few seconds.
"""

from __future__ import annotations

import itertools
import math
import socket
import statistics
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controlcore.dynamics import platform_wrench_to_pose
from controlcore.interfaces import WrenchSample, WrenchSource
from drivers.netft import (
    RECORD_SIZE,
    SEQUENCE_MODULUS,
    NetFTClient,
    NetFTConfig,
    NetFTError,
    NetFTTimeoutError,
    RDTCommand,
    RDTError,
    RDTRecord,
    RDTStream,
    SequenceTracker,
    build_request,
    counts_to_wrench,
    mounting_matrix,
    pack_records,
    parse_records,
    sensor_to_platform_wrench,
)
from tests.rdt_peer import CMD_BIAS, CMD_BUFFERED, CMD_REALTIME, CMD_STOP, RDTPeer, encode_record

PROPS = settings(max_examples=200, deadline=None, derandomize=True, database=None)
MOD = SEQUENCE_MODULUS
LOAD = (1.5, -2.25, 30.0, 0.125, -0.5, 0.0625)  # N, N·m: exact in counts at 1e6 counts/unit


def wait_until(predicate: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return predicate()
        time.sleep(0.001)
    return True


def reads(ft: NetFTClient, wrench, atol: float = 1e-9) -> Callable[[], bool]:
    return lambda: bool(np.allclose(ft.read_wrench().wrench, wrench, rtol=0.0, atol=atol))


@pytest.fixture
def peer() -> Iterator[RDTPeer]:
    with RDTPeer(wrench=LOAD) as p:
        yield p


@pytest.fixture
def silent_port() -> Iterator[int]:
    """A bound UDP port on loopback that never answers."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        yield s.getsockname()[1]
    finally:
        s.close()


def client(port: int, **kw) -> NetFTClient:
    return NetFTClient(NetFTConfig("127.0.0.1", port=port, **kw))


def streaming(ft: NetFTClient, n: int = 20) -> NetFTClient:
    start = ft.stats.accepted
    assert wait_until(lambda: ft.stats.accepted >= start + n), f"no stream: {ft.stats}"
    return ft


def be(value: int, signed: bool = False) -> bytes:
    return value.to_bytes(4, "big", signed=signed)


# wire format ----------------------------------------------------------------------------------------


def test_requests_are_8_big_endian_bytes():
    assert build_request(RDTCommand.START_REALTIME) == bytes.fromhex("1234 0002 00000000")
    assert build_request(RDTCommand.SET_SOFTWARE_BIAS, 0x01020304) == bytes.fromhex("1234 0042 01020304")
    assert build_request(RDTCommand.STOP) == bytes.fromhex("1234 0000 00000000")
    assert build_request(RDTCommand.START_BUFFERED, MOD - 1)[4:] == b"\xff" * 4
    for bad in ((0x10000, 0), (-1, 0), (2, MOD), (2, -1)):
        with pytest.raises(ValueError):
            build_request(*bad)


def test_a_record_is_read_in_the_documented_layout():
    counts = (1, -1, 990_000_000, -2, 3, -(2**31))
    data = be(7) + be(0xFFFFFFFE) + be(0x80000001) + b"".join(be(c, signed=True) for c in counts)
    assert len(data) == RECORD_SIZE
    (rec,) = parse_records(data)
    assert rec == RDTRecord(7, 0xFFFFFFFE, 0x80000001, counts)
    assert (rec.rdt_sequence, rec.ft_sequence, rec.status, rec.counts) == (7, 0xFFFFFFFE, 0x80000001, counts)
    assert parse_records(data * 3) == [rec] * 3
    assert parse_records(memoryview(data)) == [rec]


u32 = st.integers(0, MOD - 1)
i32 = st.integers(-(2**31), 2**31 - 1)
records = st.builds(RDTRecord, u32, u32, u32, st.tuples(i32, i32, i32, i32, i32, i32))


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(st.lists(records, min_size=1, max_size=12))
def test_pack_and_parse_round_trip(recs):
    data = pack_records(recs)
    assert len(data) == RECORD_SIZE * len(recs)
    assert parse_records(data) == recs
    # the peer's own encoder agrees byte for byte
    assert b"".join(encode_record(*r) for r in recs) == data


def test_pack_records_refuses_out_of_range_fields():
    with pytest.raises(ValueError):
        pack_records([(MOD, 0, 0, (0,) * 6)])
    with pytest.raises(ValueError):
        pack_records([(1, 0, 0, (2**31, 0, 0, 0, 0, 0))])
    with pytest.raises(ValueError):
        pack_records([(1, 0, 0, (0,) * 5)])


@pytest.mark.parametrize("n", [0, 1, 8, 35, 37, 71, 73, 1000])
def test_lengths_not_a_positive_multiple_of_36_are_rejected(n):
    with pytest.raises(RDTError, match=f"got {n}"):
        parse_records(bytes(n))
    assert issubclass(RDTError, ValueError)


@PROPS
@given(st.binary(max_size=400))
def test_arbitrary_bytes_raise_nothing_but_rdterror(data):
    try:
        recs = parse_records(data)
    except RDTError:
        assert len(data) == 0 or len(data) % RECORD_SIZE
    else:
        assert len(recs) == len(data) // RECORD_SIZE > 0
    stream = RDTStream()
    accepted = stream.feed(data)  # never raises
    assert stream.datagrams == 1 and len(accepted) <= len(data) // RECORD_SIZE


def test_counts_convert_with_cpf_and_cpt():
    np.testing.assert_array_equal(
        counts_to_wrench((1_000_000, -2_000_000, 0, 500_000, 0, -1)), [1, -2, 0, 0.5, 0, -1e-6]
    )
    got = counts_to_wrench((4000, -8000, 12000, 500, -1000, 250), cpf=4000.0, cpt=500.0)
    np.testing.assert_allclose(got, [1.0, -2.0, 3.0, 1.0, -2.0, 0.5], rtol=1e-15)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="cpf"):
            counts_to_wrench((0,) * 6, cpf=bad)
        with pytest.raises(ValueError, match="cpt"):
            counts_to_wrench((0,) * 6, cpt=bad)


# ordering -------------------------------------------------------------------------------------------


def feed(tracker: SequenceTracker, seqs) -> list[int]:
    return [s for s in seqs if tracker.accept(s)]


def test_tracker_counts_gaps_duplicates_and_reordering():
    t = SequenceTracker()
    assert feed(t, [1, 2, 3, 6, 6, 5, 7, 2, 10]) == [1, 2, 3, 6, 7, 10]
    assert (t.accepted, t.lost, t.duplicates, t.reordered, t.stale) == (6, 2 + 2, 1, 2, 0)
    assert t.out_of_order == 3 and t.last == 10


def test_tracker_wraps_at_2_to_the_32():
    t = SequenceTracker(restart_window=MOD - 1)  # accept any first sequence
    assert feed(t, [MOD - 3, MOD - 2, MOD - 1, 0, 1, 2]) == [MOD - 3, MOD - 2, MOD - 1, 0, 1, 2]
    assert t.lost == 0
    assert feed(t, [MOD - 1, 2, 0]) == []  # older across the wrap, a duplicate, older
    assert (t.reordered, t.duplicates) == (2, 1)
    t2 = SequenceTracker(restart_window=MOD - 1)
    assert feed(t2, [MOD - 2, 3]) == [MOD - 2, 3]  # MOD-1, 0, 1, 2 lost across the wrap
    assert t2.lost == 4


def test_tracker_rejects_implausible_jumps():
    t = SequenceTracker(max_gap=1000)
    assert feed(t, [1, 1002, 1001, 1002, 40_000]) == [1, 1001, 1002]
    assert t.stale == 2 and t.reordered == 0 and t.lost == 999


def test_a_restart_takes_a_new_stream_and_drops_the_old_one():
    t = SequenceTracker(restart_window=100)
    assert feed(t, [150]) == []  # a new tracker waits for a stream that starts near 1
    assert feed(t, [3, 4]) == [3, 4] and t.lost == 2
    assert feed(t, range(5, 60)) == list(range(5, 60))
    t.restart()  # start request sent at rdt_sequence 59
    # stragglers of the old stream (60, 61, 59, and 62 after the new stream began) are stale
    assert feed(t, [60, 61, 59, 1, 62, 2, 3]) == [1, 2, 3]
    assert t.stale == 1 + 4 and t.reordered == t.duplicates == 0 and t.lost == 2
    assert feed(t, range(4, 70)) == list(range(4, 70))  # the new stream passes the old one's numbers
    t.restart()
    assert feed(t, [500, 2]) == [2] and t.lost == 2 + 1  # 500 is beyond the window
    assert t.stale == 6


@PROPS
@given(st.integers(0, MOD - 1), st.lists(st.integers(0, 60), min_size=1, max_size=80))
def test_tracker_accepts_a_strictly_increasing_subsequence(first, offsets):
    t = SequenceTracker(restart_window=MOD - 1)
    arrivals = [(first + 1 + o) % MOD for o in offsets]  # any order, duplicates, gaps, across the wrap
    arrivals[0] = (first + 1) % MOD or 1
    accepted = feed(t, arrivals)
    unwrapped = [(s - arrivals[0]) % MOD for s in accepted]
    assert unwrapped == sorted(set(unwrapped))
    assert t.accepted + t.duplicates + t.reordered + t.stale == len(arrivals)
    initial_loss = arrivals[0] - 1 if arrivals[0] - 1 <= t.max_gap else 0  # a stream begins at 1
    assert t.accepted + t.lost - initial_loss == unwrapped[-1] + 1
    assert t.last == accepted[-1]


def test_stream_latches_status_of_accepted_records_only():
    s = RDTStream()
    rec = lambda seq, status: RDTRecord(seq, seq + 100, status, (seq, 0, 0, 0, 0, 0))  # noqa: E731
    assert s.feed(pack_records([rec(1, 0), rec(2, 0x4), rec(3, 0)])) == [rec(1, 0), rec(2, 0x4), rec(3, 0)]
    assert (s.status_latched, s.last_status) == (0x4, 0)
    assert s.feed(pack_records([rec(2, 0x80000000)])) == []  # old record: its status says nothing
    assert s.feed(b"\x00" * 37) == [] and s.malformed == 1
    assert s.feed(pack_records([rec(5, 0x1), rec(4, 0), rec(6, 0)])) == [rec(5, 1), rec(6, 0)]
    assert (s.status_latched, s.datagrams, s.records, s.tracker.lost, s.tracker.reordered) == (0x5, 4, 7, 1, 2)


# mounting -------------------------------------------------------------------------------------------

RZ90 = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))  # sensor x along platform y


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_a_force_through_an_offset_sensor_origin_has_a_moment_about_om():
    p = (0.0, 0.0, 0.05)  # sensor origin 50 mm above Om along z_M
    w = sensor_to_platform_wrench((10.0, 0.0, 0.0, 0.0, 0.0, 0.0), position_m=p)
    np.testing.assert_allclose(w, [10.0, 0.0, 0.0, 0.0, 0.5, 0.0], atol=1e-15)  # p x f = 0.05 z x 10 x
    w = sensor_to_platform_wrench((0.0, 0.0, -20.0, 0.0, 0.0, 0.0), position_m=(0.1, 0.0, 0.0))
    np.testing.assert_allclose(w, [0.0, 0.0, -20.0, 0.0, 2.0, 0.0], atol=1e-15)  # 0.1 x x -20 z = +2 y
    # a pure couple is the same about every point
    np.testing.assert_allclose(sensor_to_platform_wrench((0, 0, 0, 1.0, 2.0, 3.0), position_m=p), [0, 0, 0, 1, 2, 3])


def test_the_mounting_rotation_turns_forces_and_moments():
    w = sensor_to_platform_wrench((1.0, 0.0, 0.0, 0.0, 0.0, 2.0), rotation=RZ90)
    np.testing.assert_allclose(w, [0.0, 1.0, 0.0, 0.0, 0.0, 2.0], atol=1e-15)
    w = sensor_to_platform_wrench((0.0, 3.0, 0.0, 0.5, 0.0, 0.0), rotation=RZ90, position_m=(0.0, 0.0, 0.1))
    # f_M = (-3, 0, 0), m = (0, 0.5, 0) + (0, 0, 0.1) x (-3, 0, 0) = (0, 0.5 - 0.3, 0)
    np.testing.assert_allclose(w, [-3.0, 0.0, 0.0, 0.0, 0.2, 0.0], atol=1e-15)


def test_power_with_any_twist_matches_the_sensor_side_computation():
    rng = np.random.default_rng(11)
    for _ in range(50):
        r, p = random_rotation(rng), rng.uniform(-0.2, 0.2, 3)
        w_s = rng.normal(size=6) * (50.0, 50.0, 50.0, 5.0, 5.0, 5.0)
        omega, v_om = rng.normal(size=3), rng.normal(size=3)  # twist of the platform, in {M}, at Om
        w_m = sensor_to_platform_wrench(w_s, r, p)
        f, m_s = r @ w_s[:3], r @ w_s[3:]
        v_s = v_om + np.cross(omega, p)  # velocity of the sensor origin
        assert w_m[:3] @ v_om + w_m[3:] @ omega == pytest.approx(f @ v_s + m_s @ omega, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(mounting_matrix(r, p) @ w_s, w_m, rtol=1e-13, atol=1e-12)


def test_config_validates_and_names_the_field():
    cfg = NetFTConfig("10.0.0.2", rotation=np.asarray(RZ90), position_m=np.array([0.0, 0.0, 0.05]))
    assert cfg.port == 49152 and cfg.cpf == cfg.cpt == 1e6 and cfg.resend_timeout_s == 0.1
    assert cfg.rotation == RZ90 and cfg.position_m == (0.0, 0.0, 0.05)
    assert cfg.start_command is RDTCommand.START_REALTIME
    assert NetFTConfig("h", streaming="buffered").start_command is RDTCommand.START_BUFFERED
    bad = {
        "address": "",
        "port": 0,
        "cpf": 0.0,
        "cpt": math.nan,
        "rotation": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0)),
        "position_m": (0.0, 0.0, 50.0),
        "resend_timeout_s": 0.0,
        "streaming": "multi",
        "host_zero": 1,
        "tare_samples": 0,
        "tare_timeout_s": -1.0,
        "restart_window": 0,
        "max_gap": 2**31,
    }
    for name, value in bad.items():
        kw = {"address": "h", name: value}
        with pytest.raises(ValueError, match=name):
            NetFTConfig(**kw)
    with pytest.raises(ValueError, match="rotation"):
        NetFTConfig("h", rotation=((1.0, 0.1, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))


# live, against the simulated box --------------------------------------------------------------------


def assert_non_blocking(ft: NetFTClient, n: int = 2000) -> None:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        ft.read_wrench()
        times.append(time.perf_counter() - t0)
    times.sort()
    assert times[n // 2] < 1e-4 and times[int(0.99 * n)] < 1e-3, (times[n // 2], times[int(0.99 * n)], times[-1])


def test_before_the_first_record_the_sample_is_nan_at_minus_infinity(silent_port):
    with client(silent_port) as ft:
        assert isinstance(ft, WrenchSource) and ft.connected
        sample = ft.read_wrench()
        assert isinstance(sample, WrenchSample) and sample.t_s == -math.inf
        assert sample.wrench.shape == (6,) and np.all(np.isnan(sample.wrench))
        assert ft.last_record is None and ft.fault() is None
        assert_non_blocking(ft)
        t, w = ft.read_pose_wrench((0.0, 0.7, 0.1, 0.0))
        assert t == -math.inf and np.all(np.isnan(w))


def test_read_wrench_never_blocks_and_the_client_survives_without_a_box(silent_port):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    free_port = s.getsockname()[1]
    s.close()  # nothing listens there now: the kernel answers port-unreachable
    with client(free_port, resend_timeout_s=0.05) as ft:
        assert_non_blocking(ft)
        assert wait_until(lambda: ft.stats.start_requests >= 3)  # keeps asking, 20 Hz here
        assert ft.connected and ft.fault() is None
        assert ft.read_wrench().t_s == -math.inf


def test_streams_the_load_in_the_platform_frame(peer):
    t_connect = time.monotonic()
    with client(peer.port) as ft:
        streaming(ft, 50)
        sample = ft.read_wrench()
        assert t_connect < sample.t_s <= time.monotonic()
        np.testing.assert_allclose(sample.wrench, LOAD, rtol=0.0, atol=1e-12)
        assert not sample.wrench.flags.writeable
        s = ft.stats
        assert s.lost == s.malformed == s.out_of_order == s.status_latched == 0
        assert s.received >= s.accepted >= 50 and s.start_requests >= 1  # > 1 only after a 0.1 s stall
        assert peer.client is not None and peer.count(CMD_REALTIME) == s.start_requests
        assert ft.last_record is not None and ft.last_record.counts == (
            1_500_000,
            -2_250_000,
            30_000_000,
            125_000,
            -500_000,
            62_500,
        )
        assert_non_blocking(ft)


def test_the_latest_sample_tracks_a_changed_load_within_milliseconds(peer):
    with client(peer.port) as ft:
        streaming(ft)
        latencies = []
        for k in range(1, 8):
            w = (float(k), -float(k), 10.0 * k, 0.01 * k, 0.0, -0.02 * k)
            t0 = time.monotonic()
            peer.set_wrench(w)
            assert wait_until(reads(ft, w, atol=1e-9), 1.0), f"load {k} not seen"
            latencies.append(ft.read_wrench().t_s - t0)
        # 1 kHz box: the next record carries the load; generous bound for a loaded CI machine
        assert statistics.median(latencies) < 0.02, latencies
        assert ft.stats.lost == 0


def test_dropped_datagrams_are_counted_as_lost(peer):
    with client(peer.port) as ft:
        streaming(ft)
        peer.drop(5)
        assert wait_until(lambda: peer.dropped == 5)
        accepted = ft.stats.accepted
        streaming(ft, 10)
        assert ft.stats.lost >= 5 and ft.stats.accepted > accepted
        assert ft.stats.out_of_order == 0 and ft.stats.stale == 0


def test_reordered_datagrams_are_dropped_and_never_replace_a_newer_sample(peer):
    with client(peer.port) as ft:
        streaming(ft)
        peer.reorder(40)
        seen = []
        deadline = time.monotonic() + 2.0
        while (peer.reordered < 40 or len(seen) < 100) and time.monotonic() < deadline:
            rec = ft.last_record
            assert rec is not None
            seen.append(rec.ft_sequence)
            time.sleep(0.0002)
        assert peer.reordered == 40
        assert wait_until(lambda: ft.stats.reordered == 40)
        assert all(b >= a for a, b in itertools.pairwise(seen)), "an older record replaced a newer one"
        assert ft.stats.lost >= 40  # each late record was first counted as a gap
        np.testing.assert_allclose(ft.read_wrench().wrench, LOAD, atol=1e-12)


def test_duplicated_datagrams_are_dropped(peer):
    with client(peer.port) as ft:
        streaming(ft)
        peer.duplicate(25)
        assert wait_until(lambda: ft.stats.duplicates == 25)
        assert ft.stats.lost == 0 and ft.stats.reordered == 0


def test_garbage_datagrams_are_counted_and_survived(peer):
    with client(peer.port) as ft:
        streaming(ft)
        bogus = encode_record(0x7FFF0000, 0, 0xDEAD, (10**9,) * 6)  # well-formed, absurd sequence
        peer.send_garbage(b"", b"\x00" * 35, b"\xff" * 37, b"x" * 100, bogus)
        assert wait_until(lambda: ft.stats.malformed == 4 and ft.stats.stale >= 1)
        streaming(ft, 20)
        np.testing.assert_allclose(ft.read_wrench().wrench, LOAD, atol=1e-12)
        assert ft.stats.status_latched == 0 and ft.fault() is None


def test_a_non_zero_status_is_latched(peer):
    with client(peer.port) as ft:
        streaming(ft)
        peer.set_status(0x80000001)
        assert wait_until(lambda: ft.stats.last_status == 0x80000001)
        peer.set_status(0)
        assert wait_until(lambda: ft.stats.last_status == 0)
        assert ft.stats.status_latched == 0x80000001
        assert "0x80000001" in (ft.fault() or "")
        ft.clear_status_latch()
        assert ft.fault() is None


def test_the_start_request_is_resent_when_the_first_is_lost(peer):
    peer.ignore(CMD_REALTIME, 1)
    t0 = time.monotonic()
    with client(peer.port, resend_timeout_s=0.1) as ft:
        streaming(ft, 5)
        assert peer.count(CMD_REALTIME) >= 2 and ft.stats.start_requests >= 2
        starts = [t for t, c, _ in peer.commands if c == CMD_REALTIME]
        assert starts[1] - starts[0] >= 0.09  # after the resend timeout, not at once
        assert ft.read_wrench().t_s - t0 >= 0.09


def test_tare_biases_the_box_and_zeroes_the_reading(peer):
    with client(peer.port) as ft:
        streaming(ft)
        ft.tare()
        assert peer.count(CMD_BIAS) == 1 and ft.stats.bias_requests == 1
        assert ft.stats.start_requests >= 2 and not ft.tare_pending  # the restart after the bias
        np.testing.assert_allclose(ft.read_wrench().wrench, 0.0, atol=1e-12)
        delta = (0.5, 0.0, -2.0, 0.0, 0.01, 0.0)
        peer.set_wrench(np.add(LOAD, delta))
        assert wait_until(reads(ft, delta, atol=1e-6)), ft.read_wrench()


def test_the_host_zero_covers_a_lost_bias_request(peer):
    peer.ignore(CMD_BIAS, 2)
    with client(peer.port) as ft:
        streaming(ft)
        ft.tare()  # the box never biased: the host zero alone gives zero
        np.testing.assert_allclose(ft.read_wrench().wrench, 0.0, atol=1e-12)
    with client(peer.port, host_zero=False) as ft:
        streaming(ft)
        ft.tare()  # without the host zero the lost bias shows
        np.testing.assert_allclose(ft.read_wrench().wrench, LOAD, atol=1e-12)


def test_tare_restarts_a_box_that_stops_streaming_on_a_bias():
    with RDTPeer(wrench=LOAD, bias_stops_streaming=True) as box, client(box.port, tare_samples=20) as ft:
        streaming(ft)
        ft.tare()
        streaming(ft, 20)
        np.testing.assert_allclose(ft.read_wrench().wrench, 0.0, atol=1e-12)


def test_tare_without_waiting_and_tare_timeouts(peer, silent_port):
    with client(peer.port) as ft:
        streaming(ft)
        ft.tare(wait=False)
        assert wait_until(lambda: not ft.tare_pending)
        assert wait_until(reads(ft, np.zeros(6), atol=1e-12))
        peer.set_wrench(np.multiply(LOAD, 2.0))
        ft.tare(wait=False)
        ft.tare()  # supersedes the first; both end together
        assert not ft.tare_pending and ft.stats.bias_requests == 3
        np.testing.assert_allclose(ft.read_wrench().wrench, 0.0, atol=1e-12)
    with client(silent_port, tare_timeout_s=0.2) as ft, pytest.raises(NetFTTimeoutError):
        ft.tare()
    with pytest.raises(NetFTError, match="connected"):
        client(peer.port).tare()


def test_close_stops_the_stream_and_the_client_is_a_context_manager(peer):
    ft = client(peer.port)
    with ft:
        streaming(ft)
    assert not ft.connected
    assert wait_until(lambda: peer.count(CMD_STOP) == 1 and not peer.streaming)
    ft.close()  # idempotent
    assert peer.count(CMD_STOP) == 1


def test_buffered_streaming_takes_every_record_of_a_datagram():
    with RDTPeer(wrench=LOAD, buffer_size=4) as box, client(box.port, streaming="buffered") as ft:
        streaming(ft, 200)
        s = ft.stats
        assert box.count(CMD_BUFFERED) == 1 and box.count(CMD_REALTIME) == 0
        assert s.received >= 4 * s.datagrams - 4 and s.lost == 0
        np.testing.assert_allclose(ft.read_wrench().wrench, LOAD, atol=1e-12)


def test_a_live_stream_crosses_the_sequence_wrap():
    with RDTPeer(wrench=LOAD, start_sequence=MOD - 100) as box, client(box.port, restart_window=MOD - 1) as ft:
        streaming(ft)
        assert wait_until(lambda: ft.last_record is not None and ft.last_record.rdt_sequence < 1000)
        streaming(ft, 20)
        assert ft.stats.lost == 0 and ft.stats.out_of_order == 0 and ft.stats.stale == 0


def test_the_mounting_transform_and_the_pose_wrench_live():
    rot, pos = RZ90, (0.01, -0.02, 0.05)
    with RDTPeer(wrench=LOAD, cpf=2000.0, cpt=40000.0) as box:
        with client(box.port, cpf=2000.0, cpt=40000.0, rotation=rot, position_m=pos) as ft:
            streaming(ft)
            expected = sensor_to_platform_wrench(LOAD, rot, pos)
            np.testing.assert_allclose(ft.read_wrench().wrench, expected, rtol=1e-12, atol=1e-12)
            y = (0.02, 0.7, 0.1, -0.05)
            t, w = ft.read_pose_wrench(y)
            assert t > 0.0
            np.testing.assert_allclose(w, platform_wrench_to_pose(expected, y), rtol=1e-12, atol=1e-12)
