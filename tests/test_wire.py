"""The Zenoh payload schema: every message round-trips, versions and bad payloads are refused."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controlcore import wire
from controlcore.kinematics import evaluate_pose
from controlcore.sessionlog import SessionLog, read_log

Y = np.array([0.0488, 0.7291, 0.0726, -0.024])


def state(**over):
    ind = evaluate_pose(Y)
    kw = dict(
        t_s=12.5,
        seq=7,
        robot="r1",
        session="s1",
        state="running",
        progress=0.25,
        phase=0.6,
        y_ref=Y,
        y=Y,
        q_ref=ind.q,
        q=ind.q,
        omega_deg=ind.omega_deg,
        omega_min_deg=ind.omega_min_deg,
        pair=ind.pair,
        det_jd=ind.det_jd,
        evader_active=False,
        sing_pin=False,
        wrench=np.arange(6.0),
        f_eva=np.zeros(4),
        f_adm=np.ones(4),
        tau=np.full(4, 10.0),
        period_ms=10.0,
        jitter_ms=0.2,
        overruns=0,
        fault=None,
    )
    kw.update(over)
    return wire.state_message(**kw)


def test_state_message_round_trips():
    msg = state()
    back = wire.decode(wire.encode(msg))
    assert back["v"] == wire.SCHEMA_VERSION
    assert back["pair"] == [3, 4]  # limbs numbered 1-4 on the wire
    assert back["y"] == pytest.approx(Y.tolist())
    assert back["omega_min_deg"] == pytest.approx(3.9148, abs=1e-4)
    assert set(back) == set(msg.to_dict())
    assert wire.StateMessage.from_json(wire.encode(msg)) == msg


def test_non_finite_values_become_null_not_invalid_json():
    raw = wire.encode(state(omega_min_deg=math.nan, wrench=[math.inf] * 6, q_ref=None))
    back = json.loads(raw)  # strict JSON
    assert back["omega_min_deg"] is None and back["wrench"] == [None] * 6 and back["q_ref"] is None
    typed = wire.StateMessage.from_json(raw)  # null numbers come back as nan
    assert math.isnan(typed.omega_min_deg) and all(math.isnan(w) for w in typed.wrench) and typed.q_ref is None
    assert typed.to_json() == raw


def test_state_message_json_is_the_schema_1_object_byte_for_byte():
    msg = state(omega_deg=[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], omega_min_deg=1.0, det_jd=0.02, pair=(0, 1))
    msg.y = msg.y_ref = [0.0488, 0.7291, 0.0726, -0.024]
    msg.q = msg.q_ref = [0.7, 0.71, 0.72, 0.73]
    msg.sent_ns = 42
    assert msg.to_json() == (
        b'{"v":1,"t_s":12.5,"seq":7,"robot":"r1","session":"s1","state":"running","progress":0.25,"phase":0.6,'
        b'"y_ref":[0.0488,0.7291,0.0726,-0.024],"y":[0.0488,0.7291,0.0726,-0.024],"q_ref":[0.7,0.71,0.72,0.73],'
        b'"q":[0.7,0.71,0.72,0.73],"omega_deg":[1.0,2.0,3.0,4.0,5.0,6.0],"omega_min_deg":1.0,"pair":[1,2],'
        b'"det_jd":0.02,"evader_active":false,"sing_pin":false,"wrench":[0.0,1.0,2.0,3.0,4.0,5.0],'
        b'"f_eva":[0.0,0.0,0.0,0.0],"f_adm":[1.0,1.0,1.0,1.0],"tau":[10.0,10.0,10.0,10.0],"period_ms":10.0,'
        b'"jitter_ms":0.2,"overruns":0,"fault":null,"sent_ns":42}'
    )
    assert wire.log_line(msg, 3) == (
        "3,12.500000,running,0.25,0.0488,0.7291,0.0726,-0.024,0.0488,0.7291,0.0726,-0.024,0.7,0.71,0.72,0.73,"
        "0.7,0.71,0.72,0.73,1,2,3,4,5,6,1,1,2,0.02,0,0,0,1,2,3,4,5,0,0,0,0,1,1,1,1,10,10,10,10"
    )
    assert wire.LOG_COLUMNS == [c for _, cols in wire.LOG_FIELDS for c in cols]
    assert wire.LOG_COLUMNS == (  # version 1's columns, as the session logs on disk and in the database have them
        ["seq", "t_s", "state", "progress"]
        + [f"y_ref_{c}" for c in ("xm", "zm", "theta", "psi")]
        + [f"y_{c}" for c in ("xm", "zm", "theta", "psi")]
        + [f"q_ref_{i}" for i in range(1, 5)]
        + [f"q_{i}" for i in range(1, 5)]
        + [f"omega_{p}_deg" for p in ("12", "13", "14", "23", "24", "34")]
        + ["omega_min_deg", "pair_i", "pair_j", "det_jd", "evader_active", "sing_pin"]
        + [f"wrench_{c}" for c in ("fx", "fy", "fz", "mx", "my", "mz")]
        + [f"f_eva_{i}" for i in range(1, 5)]
        + [f"f_adm_{i}" for i in range(1, 5)]
        + [f"tau_{i}" for i in range(1, 5)]
    )


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"v": 2}, "schema version 2"),
        ({"v": None}, "schema version None"),
        ({"y": [0.0, 1.0]}, "'y' must be 4 numbers"),
        ({"wrench": [0.0] * 5 + ["x"]}, "'wrench' must be a number"),
        ({"pair": [0, 5]}, "'pair' must be two limb numbers"),
        ({"seq": 1.5}, "'seq' must be of type int"),
        ({"overruns": True}, "'overruns' must be of type int"),
        ({"evader_active": 1}, "'evader_active' must be of type bool"),
        ({"session": 3}, "'session' must be of type str or NoneType"),
    ],
)
def test_state_messages_of_another_version_or_shape_are_refused(change, message):
    obj = json.loads(wire.encode(state()))
    obj.update(change)
    with pytest.raises(wire.WireError, match=message):
        wire.StateMessage.from_json(json.dumps(obj))


def test_a_state_message_without_a_field_is_refused_naming_it():
    obj = json.loads(wire.encode(state()))
    del obj["tau"]
    with pytest.raises(wire.WireError, match="'tau' is missing"):
        wire.StateMessage.from_json(json.dumps(obj))


def test_events_and_replies_round_trip():
    ev = wire.event("fault", 3.0, "r1", "s1", "stale pose", cause="stale pose", **{"from": "running", "to": "faulted"})
    assert wire.decode(wire.encode(ev)) == ev
    rep = wire.reply(False, "idle", "cannot start while idle")
    assert wire.decode(wire.encode(rep)) == rep


@pytest.mark.parametrize(
    ("payload", "message"),
    [(b"not json", "not JSON"), (b"[1, 2]", "not a JSON object"), (b'{"v": 99}', "schema version")],
)
def test_bad_payloads_are_refused(payload, message):
    with pytest.raises(wire.WireError, match=message):
        wire.decode(payload)


@pytest.mark.parametrize("robot", ["", "a/b", "r*", "x?y", "has#"])
def test_robot_ids_that_would_break_key_expressions_are_refused(robot):
    with pytest.raises(wire.WireError, match="robot id"):
        wire.keys(robot)


def test_log_lines_match_the_columns_and_read_back(tmp_path):
    log = SessionLog(tmp_path, "s1", "r1", 0.01, 0.0)
    for k in range(5):
        line = wire.log_line(state(seq=k), k)
        assert len(line.split(",")) == len(wire.LOG_COLUMNS)
        log.append(line)
    log.close("finished")
    content = read_log(tmp_path / "s1.csv")
    assert content.complete and content.meta["session"] == "s1" and content.meta["robot"] == "r1"
    assert [int(r[0]) for r in content.rows] == list(range(5))
    row = dict(zip(content.columns, content.rows[0], strict=True))
    assert float(row["omega_min_deg"]) == pytest.approx(3.9148, abs=1e-4) and row["state"] == "running"
    with pytest.raises(FileExistsError):
        SessionLog(tmp_path, "s1", "r1", 0.01, 0.0)  # a session's log is never overwritten
