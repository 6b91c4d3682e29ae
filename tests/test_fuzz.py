"""Property-based fuzzing of the three input parsers that take bytes from outside: exercise tables
(``controlcore.profiles``), NatNet packets (``drivers.natnet._wire``) and Net F/T RDT records
(``drivers.netft._wire``).

Each parser must raise only its documented error on any input (TableError, NatNetError, RDTError), and
values packed by the test-side builders (written apart from the parsers) must come back unchanged. Inputs
are drawn both at random and as structured tables/packets that are then mutated, which reaches far deeper
into the parsers than random bytes do.

The default budget keeps the whole module under about 10 s. To fuzz longer, raise the number of examples
per property, e.g.::

    GENU_FUZZ_EXAMPLES=20000 .venv/bin/python -m pytest tests/test_fuzz.py -q

(each property then runs that many examples; hypothesis keeps failures in .hypothesis/ and replays them).
"""

from __future__ import annotations

import os
import struct
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from controlcore.profiles import FORCE_COLUMNS, POSE_COLUMNS, TIME_COLUMNS, TableError, parse_table
from controlcore.tables import read_table
from drivers.natnet._wire import (
    NatNetError,
    parse_frame,
    parse_message,
    parse_modeldef,
    parse_server_info,
)
from drivers.netft._wire import RECORD_SIZE, RDTError, RDTRecord, RDTStream, pack_records, parse_records
from tests.natnet_server import Body, Extras, Marker, Suffix, frame_payload, modeldef_payload, pack, server_info_payload
from tests.rdt_peer import encode_record

EXAMPLES = int(os.environ.get("GENU_FUZZ_EXAMPLES", "100"))
FUZZ = settings(
    max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]


# ======================================================================================================
# Exercise tables

# Pieces a table file is made of, so that random text is often nearly a table (deep paths) and sometimes not.
_TOKENS = st.one_of(
    st.sampled_from(["xm", "zm", "theta", "psi", "f_xm", "f_zm", "m_theta", "m_psi", "t", "t_s", "time", "XM"]),
    st.sampled_from(["nan", "inf", "-inf", "1e309", "-0", "0x10", "1_0", "", "#", "é", "\ufeff", "\x00"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.text(max_size=6),
)
_SEPS = st.sampled_from([" ", "\t", ",", ";", ", ", "  ", "\u00a0", "\u2028"])
_ENDS = st.sampled_from(["\n", "\r\n", "\r", "\x0c", "\n\n", "\n# comment\n"])
_table_like = st.lists(st.tuples(st.lists(_TOKENS, min_size=0, max_size=7), _SEPS, _ENDS), min_size=0, max_size=12).map(
    lambda lines: "".join(sep.join(cells) + end for cells, sep, end in lines)
)
_dt = st.one_of(st.none(), st.sampled_from([0.01, 0.001, 0.5]))
_columns = st.sampled_from([POSE_COLUMNS, FORCE_COLUMNS])


def _parse_or_table_error(text: str, columns: tuple[str, ...], dt_s: float | None) -> None:
    try:
        out = parse_table(text, columns, "fuzz", dt_s)
    except TableError:
        return
    assert out.ndim == 2 and out.shape[1] == len(columns) and len(out) >= 1
    assert np.isfinite(out).all()


@FUZZ
@given(text=st.one_of(st.text(max_size=400), _table_like), columns=_columns, dt_s=_dt)
def test_any_text_parses_or_raises_table_error(text, columns, dt_s):
    _parse_or_table_error(text, columns, dt_s)


@FUZZ
@given(data=st.one_of(st.binary(max_size=400), _table_like.map(lambda s: s.encode("utf-8"))), dt_s=_dt)
def test_any_file_bytes_read_or_raise_table_error(data, dt_s):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.txt"
        path.write_bytes(data)
        try:
            out = read_table(path, POSE_COLUMNS, dt_s)
        except TableError:
            return
    assert out.shape[1] == 4 and np.isfinite(out).all()


_finite = st.floats(allow_nan=False, allow_infinity=False)
_tables = st.integers(1, 40).flatmap(lambda n: hnp.arrays(np.float64, (n, 4), elements=_finite))
_newline = st.sampled_from(["\n", "\r\n", "\r"])
_bom = st.sampled_from(["", "\ufeff"])


def _lab_text(y: np.ndarray, sep: str, nl: str) -> str:
    """The lab's format: no header, one row per line; repr is the shortest text that reads back exactly."""
    return "".join(sep.join(repr(float(v)) for v in row) + nl for row in y)


def _csv_text(y: np.ndarray, columns, order, time_col, dt_s: float, extra: bool, sep: str, nl: str) -> str:
    names = [columns[i] for i in order] + ([time_col] if time_col else []) + (["note"] if extra else [])
    lines = [sep.join(n.upper() if k % 2 else n for k, n in enumerate(names))]
    for k, row in enumerate(y):
        cells = [repr(float(row[i])) for i in order]
        cells += [repr(k * dt_s)] if time_col else []
        cells += ["7"] if extra else []
        lines.append(sep.join(cells))
    return nl.join(lines) + nl


@FUZZ
@given(y=_tables, sep=st.sampled_from([" ", "\t", "  ", " \t"]), nl=_newline, comment=st.booleans())
def test_lab_text_round_trip(y, sep, nl, comment):
    text = _lab_text(y, sep, nl)
    if comment:
        text = f"# exported by the lab{nl}{nl}" + text
    np.testing.assert_array_equal(parse_table(text, POSE_COLUMNS, "lab", 0.01), y)


@FUZZ
@given(
    y=_tables,
    columns=_columns,
    order=st.permutations(range(4)),
    time_col=st.sampled_from([None, *TIME_COLUMNS]),
    dt_s=st.sampled_from([0.01, 0.002, 0.25]),
    extra=st.booleans(),
    sep=st.sampled_from([",", ";", ", "]),
    nl=_newline,
)
def test_csv_round_trip(y, columns, order, time_col, dt_s, extra, sep, nl):
    text = _csv_text(y, columns, order, time_col, dt_s, extra, sep, nl)
    out = parse_table(text, columns, "csv", dt_s)
    np.testing.assert_array_equal(out, y)  # columns found by name, whatever their order in the file


@FUZZ
@given(y=_tables, csv=st.booleans(), nl=_newline, bom=_bom)
def test_a_table_file_round_trips_with_any_line_ending_and_a_bom(y, csv, nl, bom):
    """What spreadsheets and editors write: CRLF or CR line ends, and a UTF-8 byte-order mark."""
    body = _csv_text(y, POSE_COLUMNS, range(4), "t", 0.01, False, ",", nl) if csv else _lab_text(y, " ", nl)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "table.csv"
        path.write_bytes((bom + body).encode("utf-8"))
        np.testing.assert_array_equal(read_table(path, POSE_COLUMNS, 0.01), y)


# ======================================================================================================
# NatNet

_f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
_i32 = st.integers(-(2**31), 2**31 - 1)
_i16 = st.integers(-(2**15), 2**15 - 1)
_u32 = st.integers(0, 2**32 - 1)
_u64 = st.integers(0, 2**64 - 1)
_vec3 = st.tuples(_f32, _f32, _f32)
_bodies = st.builds(Body, _i32, _vec3, st.tuples(_f32, _f32, _f32, _f32), _f32, _i16)
_markers = st.builds(Marker, _i32, _vec3, _f32, _i16, _f32)
_name = st.text(st.characters(exclude_characters="\x00", exclude_categories=("Cs",)), max_size=12)
_channels = st.lists(
    st.tuples(_i32, st.lists(st.lists(_f32, max_size=3).map(tuple), max_size=3).map(tuple)), max_size=2
)
_extras = st.builds(
    Extras,
    marker_sets=st.lists(st.tuples(_name, st.lists(_vec3, max_size=3).map(tuple)), max_size=2).map(tuple),
    legacy_markers=st.lists(_vec3, max_size=3).map(tuple),
    skeletons=st.lists(st.tuples(_i32, st.lists(_bodies, max_size=2).map(tuple)), max_size=2).map(tuple),
    assets=st.lists(
        st.tuples(_i32, st.lists(_bodies, max_size=2).map(tuple), st.lists(_markers, max_size=2).map(tuple)),
        max_size=2,
    ).map(tuple),
    labeled_markers=st.lists(_markers, max_size=3).map(tuple),
    force_plates=_channels.map(tuple),
    devices=_channels.map(tuple),
)
_suffix = st.builds(
    Suffix,
    _u32,
    _u32,
    st.floats(allow_nan=False, allow_infinity=False),
    _u64,
    _u64,
    _u64,
    _u32,
    _u32,
    _i16,
)


def _natnet_only(parse, *args, **kwargs) -> None:
    try:
        parse(*args, **kwargs)
    except NatNetError:
        pass


def _every_natnet_parser(data: bytes, version) -> None:
    _natnet_only(parse_message, data)
    _natnet_only(parse_server_info, data)
    for check in (True, False):
        _natnet_only(parse_frame, data, version, check_sizes=check)
        _natnet_only(parse_modeldef, data, version, check_sizes=check)


@FUZZ
@given(
    version=st.sampled_from(VERSIONS),
    n=_i32,
    bodies=st.lists(_bodies, max_size=4),
    extras=_extras,
    suffix=_suffix,
    ptp_in_40=st.booleans(),
)
def test_natnet_frames_round_trip(version, n, bodies, extras, suffix, ptp_in_40):
    payload = frame_payload(version, n, bodies, extras, suffix, ptp_in_40=ptp_in_40)
    message_id, body = parse_message(pack(7, payload))
    frame = parse_frame(body, version)
    assert message_id == 7 and frame.frame_number == n
    assert [(b.id, b.position, b.quaternion, b.mean_error, b.params) for b in frame.rigid_bodies] == [
        (b.id, b.position, b.quaternion, b.mean_error, b.params) for b in bodies
    ]
    v41 = version >= (4, 1)
    assert (frame.timecode, frame.timecode_sub, frame.timestamp_s, frame.params) == (
        suffix.timecode,
        suffix.timecode_sub,
        suffix.timestamp_s,
        suffix.params,
    )
    assert (frame.mid_exposure_ticks, frame.data_received_ticks, frame.transmit_ticks) == (
        suffix.mid_exposure,
        suffix.data_received,
        suffix.transmit,
    )
    has_ptp = v41 or (version == (4, 0) and ptp_in_40)
    assert (frame.ptp_sec, frame.ptp_frac) == ((suffix.ptp_sec, suffix.ptp_frac) if has_ptp else (None, None))
    counts = (len(extras.marker_sets), len(extras.legacy_markers), len(extras.skeletons))
    assert (frame.n_marker_sets, frame.n_legacy_markers, frame.n_skeletons) == counts
    assert frame.n_assets == (len(extras.assets) if v41 else 0)
    assert (frame.n_labeled_markers, frame.n_force_plates, frame.n_devices) == (
        len(extras.labeled_markers),
        len(extras.force_plates),
        len(extras.devices),
    )


@FUZZ
@given(version=st.sampled_from(VERSIONS), names=st.dictionaries(_i32, _name, max_size=4))
def test_natnet_modeldef_round_trips(version, names):
    md = parse_modeldef(modeldef_payload(version, names), version)
    assert md.complete and md.rigid_bodies == names


@FUZZ
@given(
    version=st.tuples(st.integers(0, 255), st.integers(0, 255)),
    name=_name,
    app=st.tuples(*[st.integers(0, 255)] * 4),
    clock=_u64,
    port=st.integers(0, 65535),
    multicast=st.booleans(),
    group=st.tuples(*[st.integers(0, 255)] * 4),
)
def test_natnet_server_info_round_trips(version, name, app, clock, port, multicast, group):
    name = name.encode()[:255].decode("utf-8", "ignore")  # char[256] with its NUL
    dotted = ".".join(map(str, group))
    info = parse_server_info(server_info_payload(version, name, app, clock, port, multicast, dotted))
    assert (info.app_name, info.app_version, info.natnet_version) == (name, app, (*version, 0, 0))
    assert (info.clock_frequency_hz, info.data_port, info.is_multicast, info.multicast_group) == (
        clock,
        port,
        multicast,
        dotted,
    )


_edits = st.lists(
    st.one_of(
        st.tuples(st.just("set"), st.integers(0, 2**16), st.integers(0, 255)),
        st.tuples(st.just("int"), st.integers(0, 2**16), st.sampled_from([-1, 0, 1, 2**31 - 1, -(2**31), 7, 38])),
        st.tuples(st.just("cut"), st.integers(0, 2**16), st.just(0)),
        st.tuples(st.just("insert"), st.integers(0, 2**16), st.integers(0, 255)),
    ),
    min_size=1,
    max_size=5,
)


def _mutate(data: bytes, edits) -> bytes:
    buf = bytearray(data)
    for kind, pos, value in edits:
        i = pos % (len(buf) + 1)
        if kind == "set" and buf:
            buf[i % len(buf)] = value
        elif kind == "int":
            buf[i : i + 4] = struct.pack("<i", value)
        elif kind == "cut":
            del buf[i:]
        elif kind == "insert":
            buf[i:i] = bytes([value])
    return bytes(buf)


@FUZZ
@given(
    version=st.sampled_from(VERSIONS),
    parse_as=st.sampled_from(VERSIONS),
    bodies=st.lists(_bodies, max_size=3),
    extras=_extras,
    suffix=_suffix,
    edits=_edits,
)
def test_mutated_natnet_frames_raise_only_natnet_error(version, parse_as, bodies, extras, suffix, edits):
    payload = _mutate(frame_payload(version, 1, bodies, extras, suffix), edits)
    _every_natnet_parser(payload, parse_as)
    _every_natnet_parser(_mutate(pack(7, payload), edits), parse_as)


@FUZZ
@given(version=st.sampled_from(VERSIONS), names=st.dictionaries(_i32, _name, max_size=3), edits=_edits)
def test_mutated_natnet_modeldefs_raise_only_natnet_error(version, names, edits):
    _every_natnet_parser(_mutate(modeldef_payload(version, names), edits), version)


@FUZZ
@given(data=st.binary(max_size=1200), version=st.one_of(st.sampled_from(VERSIONS), st.tuples(_i32, _i32)))
def test_random_bytes_raise_only_natnet_error(data, version):
    _every_natnet_parser(data, version)


# ======================================================================================================
# Net F/T RDT

_records = st.builds(RDTRecord, _u32, _u32, _u32, st.tuples(*[_i32] * 6))


@FUZZ
@given(recs=st.lists(_records, min_size=1, max_size=20))
def test_rdt_records_round_trip(recs):
    data = pack_records(recs)
    assert data == b"".join(encode_record(*r) for r in recs)
    assert parse_records(data) == recs
    assert parse_records(bytearray(data)) == parse_records(memoryview(data)) == recs


@FUZZ
@given(
    data=st.one_of(
        st.binary(max_size=800), st.integers(1, 12).flatmap(lambda n: st.binary(min_size=36 * n, max_size=36 * n))
    )
)
def test_any_rdt_datagram_parses_or_raises_rdt_error_and_repacks_byte_for_byte(data):
    try:
        recs = parse_records(data)
    except RDTError:
        assert len(data) % RECORD_SIZE or not data
    else:
        assert len(recs) == len(data) // RECORD_SIZE and pack_records(recs) == data
    stream = RDTStream()
    accepted = stream.feed(data)  # never raises: a malformed datagram is counted
    assert stream.malformed == (0 if len(data) and not len(data) % RECORD_SIZE else 1)
    assert len(accepted) <= len(data) // RECORD_SIZE


# Regressions found by the round trips above (the fixes are in controlcore/profiles.py).


def test_regression_cr_only_line_ends_are_rows():
    """A table with CR line ends (old Mac, some spreadsheets) was one long row: 'row 1 has 8 columns'."""
    y = parse_table("xm,zm,theta,psi\r0.1,0.7,0.0,0.0\r0.2,0.7,0.0,0.0\r", POSE_COLUMNS, "cr.csv", 0.01)
    np.testing.assert_array_equal(y, [[0.1, 0.7, 0.0, 0.0], [0.2, 0.7, 0.0, 0.0]])
    with np.testing.assert_raises_regex(TableError, "cr row 3 column zm is not a number"):
        parse_table("0.1 0.7 0 0\r0.1 0.7 0 0\r0.1 x 0 0\r", POSE_COLUMNS, "cr")


def test_regression_a_utf8_bom_before_a_table_file_is_ignored():
    """Spreadsheets write "CSV UTF-8" with a byte-order mark: read_table refused it (the upload accepted it)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "excel.csv"
        path.write_bytes(b"\xef\xbb\xbfxm,zm,theta,psi\r\n0.1,0.7,0.0,0.0\r\n")
        np.testing.assert_array_equal(read_table(path), [[0.1, 0.7, 0.0, 0.0]])
