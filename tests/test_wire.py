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
    assert set(back) == set(msg)


def test_non_finite_values_become_null_not_invalid_json():
    raw = wire.encode(state(omega_min_deg=math.nan, wrench=[math.inf] * 6, q_ref=None))
    back = json.loads(raw)  # strict JSON
    assert back["omega_min_deg"] is None and back["wrench"] == [None] * 6 and back["q_ref"] is None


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
