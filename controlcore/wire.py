"""The control core's Zenoh API: key expressions and payloads, the only schema (version SCHEMA_VERSION).

Keys, for a robot id ``<robot>``:

| key | kind | payload |
|---|---|---|
| ``genu/<robot>/state`` | publication, every tick | StateMessage (JSON object) |
| ``genu/<robot>/events`` | publication | Event (JSON object) |
| ``genu/<robot>/alive`` | liveliness token | - |
| ``genu/<robot>/cmd/<verb>`` | queryable | request JSON (load only); reply ``{"v", "ok", "reason", "state", ...}`` |
| ``genu/<robot>/log/<session>`` | queryable | the session log (CSV, LOG_COLUMNS), ``?from=<seq>`` |

Every payload carries ``"v": SCHEMA_VERSION``; a consumer refuses a version it does not know.  State
messages also carry ``sent_ns``, the publisher's CLOCK_MONOTONIC at the put (comparable between the
processes of one host only: for latency measurements).

The state message is typed (``StateMessage``); its JSON object and its session-log line are made from
the same fields, and ``LOG_FIELDS`` says which columns of the log (``LOG_COLUMNS``) each field fills.
Units are SI (m, rad, N, N·m, s) except angles named ``_deg`` (Omega, the paper's degrees) and loop
figures named ``_ms``.  Limb numbers in ``pair`` are 1-4.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # numpy arrays are welcome where floats are (state_message lists them); no import at run time
    import numpy as np
    from numpy.typing import NDArray

    Floats = Sequence[float] | NDArray[np.float64]

__all__ = [
    "COMMANDS",
    "LOG_COLUMNS",
    "LOG_FIELDS",
    "SCHEMA_VERSION",
    "StateMessage",
    "WireError",
    "decode",
    "encode",
    "event",
    "keys",
    "log_head",
    "log_line",
    "reply",
    "state_message",
]

SCHEMA_VERSION = 1
COMMANDS = ("load", "start", "pause", "resume", "stop", "estop", "status")

_POSE = ("xm", "zm", "theta", "psi")
_LIMBS = ("1", "2", "3", "4")

# The session log's columns, per StateMessage field, in the log's order (the flight recorder's columns):
# one line per tick of a session.  ``seq`` is the line's number in the session, not the message's seq.
LOG_FIELDS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("seq", ("seq",)),
    ("t_s", ("t_s",)),
    ("state", ("state",)),
    ("progress", ("progress",)),
    ("y_ref", tuple(f"y_ref_{c}" for c in _POSE)),
    ("y", tuple(f"y_{c}" for c in _POSE)),
    ("q_ref", tuple(f"q_ref_{i}" for i in _LIMBS)),
    ("q", tuple(f"q_{i}" for i in _LIMBS)),
    ("omega_deg", tuple(f"omega_{p}_deg" for p in ("12", "13", "14", "23", "24", "34"))),
    ("omega_min_deg", ("omega_min_deg",)),
    ("pair", ("pair_i", "pair_j")),
    ("det_jd", ("det_jd",)),
    ("evader_active", ("evader_active",)),
    ("sing_pin", ("sing_pin",)),
    ("wrench", tuple(f"wrench_{c}" for c in ("fx", "fy", "fz", "mx", "my", "mz"))),
    ("f_eva", tuple(f"f_eva_{i}" for i in _LIMBS)),
    ("f_adm", tuple(f"f_adm_{i}" for i in _LIMBS)),
    ("tau", tuple(f"tau_{i}" for i in _LIMBS)),
)
LOG_COLUMNS = [c for _, cols in LOG_FIELDS for c in cols]
_LOG_SEQ, _LOG_STATE = LOG_COLUMNS.index("seq"), LOG_COLUMNS.index("state")
# After seq, t_s and state (formatted apart): (field, number of columns, whether it may be None).
_LOG_REST = tuple((name, len(cols), name in ("y_ref", "q_ref")) for name, cols in LOG_FIELDS[3:])


class WireError(ValueError):
    """A payload that is not a message of this schema."""


def keys(robot: str) -> dict[str, str]:
    if not robot or any(c in robot for c in "/*$?#") or not robot.isprintable():
        raise WireError(f"robot id {robot!r} must be a non-empty name without '/', '*', '$', '?' or '#'")
    base = f"genu/{robot}"
    return {
        "state": f"{base}/state",
        "events": f"{base}/events",
        "alive": f"{base}/alive",
        "cmd": f"{base}/cmd",
        "log": f"{base}/log",
    }


def _clean(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


def encode(obj: dict | StateMessage) -> bytes:
    """Compact JSON; non-finite floats become null (JSON has no NaN)."""
    d = obj.to_dict() if isinstance(obj, StateMessage) else obj
    try:  # the common case, every float finite: no walk over the values
        return json.dumps(d, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        return json.dumps({k: _clean(v) for k, v in d.items()}, separators=(",", ":"), allow_nan=False).encode()


def decode(payload: bytes | str) -> dict:
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError):
        raise WireError("payload is not JSON") from None
    if not isinstance(obj, dict):
        raise WireError("payload is not a JSON object")
    if obj.get("v", SCHEMA_VERSION) != SCHEMA_VERSION:
        raise WireError(f"schema version {obj.get('v')!r} is not {SCHEMA_VERSION}")
    return obj


@dataclass(slots=True)
class StateMessage:
    """The state publication: everything a live view and a recorder need from one tick.

    Fields hold the wire's values: lists of floats (non-finite where the core had no value, null in JSON),
    limb numbers 1-4 in ``pair``.  Not frozen: the telemetry thread builds one per tick and stamps
    ``sent_ns`` at the put.
    """

    t_s: float
    seq: int
    robot: str
    session: str | None
    state: str
    progress: float
    phase: float
    y_ref: list[float] | None  # m, m, rad, rad: the profile's pose now (None outside an exercise)
    y: list[float]  # the measured pose
    q_ref: list[float] | None  # m: the commanded lengths (None without a controller)
    q: list[float]  # m: the encoder lengths
    omega_deg: list[float]  # the six OTS angles Omega_ij
    omega_min_deg: float
    pair: tuple[int, int]  # the limbs of Omega_min, 1-4
    det_jd: float
    evader_active: bool
    sing_pin: bool
    wrench: list[float]  # N, N·m in {M}
    f_eva: list[float]  # N
    f_adm: list[float]  # N
    tau: list[float]  # N
    period_ms: float
    jitter_ms: float
    overruns: int
    fault: str | None
    sent_ns: int | None = None  # CLOCK_MONOTONIC at the put; absent from the JSON while None

    def to_dict(self) -> dict[str, Any]:
        """The JSON object's fields, ``v`` first, in the schema's order."""
        d = {
            "v": SCHEMA_VERSION,
            "t_s": self.t_s,
            "seq": self.seq,
            "robot": self.robot,
            "session": self.session,
            "state": self.state,
            "progress": self.progress,
            "phase": self.phase,
            "y_ref": self.y_ref,
            "y": self.y,
            "q_ref": self.q_ref,
            "q": self.q,
            "omega_deg": self.omega_deg,
            "omega_min_deg": self.omega_min_deg,
            "pair": self.pair,
            "det_jd": self.det_jd,
            "evader_active": self.evader_active,
            "sing_pin": self.sing_pin,
            "wrench": self.wrench,
            "f_eva": self.f_eva,
            "f_adm": self.f_adm,
            "tau": self.tau,
            "period_ms": self.period_ms,
            "jitter_ms": self.jitter_ms,
            "overruns": self.overruns,
            "fault": self.fault,
        }
        if self.sent_ns is not None:
            d["sent_ns"] = self.sent_ns
        return d

    def to_json(self) -> bytes:
        return encode(self.to_dict())

    @classmethod
    def from_json(cls, payload: bytes | str) -> StateMessage:
        """Decode a state message; WireError for another schema version, a missing field or a field of the
        wrong shape (null numbers come back as nan)."""
        obj = decode(payload)
        if obj.get("v") != SCHEMA_VERSION:
            raise WireError(f"schema version {obj.get('v')!r} is not {SCHEMA_VERSION}")
        return cls(**{f.name: _field(f.name, obj) for f in _FIELDS})


_FIELDS = fields(StateMessage)
_SIZES = {"y_ref": 4, "y": 4, "q_ref": 4, "q": 4, "omega_deg": 6, "wrench": 6, "f_eva": 4, "f_adm": 4, "tau": 4}
_NUMBERS = ("t_s", "progress", "phase", "omega_min_deg", "det_jd", "period_ms", "jitter_ms")
# The other fields' JSON types (bool is an int in Python: the integer fields refuse it apart).
_TYPES: dict[str, tuple[type, ...]] = {
    "seq": (int,),
    "overruns": (int,),
    "sent_ns": (int, type(None)),
    "robot": (str,),
    "state": (str,),
    "session": (str, type(None)),
    "fault": (str, type(None)),
    "evader_active": (bool,),
    "sing_pin": (bool,),
}


def _number(v: Any) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError("must be a number or null")
    return v


def _field(name: str, obj: dict) -> Any:
    if name not in obj:
        if name == "sent_ns":
            return None
        raise WireError(f"state message field {name!r} is missing")
    v = obj[name]
    try:
        if name in _SIZES:
            if v is None and name in ("y_ref", "q_ref"):
                return None
            if not isinstance(v, list) or len(v) != _SIZES[name]:
                raise ValueError(f"must be {_SIZES[name]} numbers")
            return [_number(x) for x in v]
        if name in _NUMBERS:
            return _number(v)
        if name == "pair":
            if not (isinstance(v, list) and len(v) == 2 and all(type(i) is int and 1 <= i <= 4 for i in v)):
                raise ValueError("must be two limb numbers 1-4")
            return (v[0], v[1])
        if not isinstance(v, _TYPES[name]) or (isinstance(v, bool) and bool not in _TYPES[name]):
            raise ValueError(f"must be of type {' or '.join(t.__name__ for t in _TYPES[name])}")
    except ValueError as exc:
        raise WireError(f"state message field {name!r} {exc}") from None
    return v


def _list(a: Any) -> list:
    return a.tolist() if hasattr(a, "tolist") else list(a)


def state_message(
    *,
    t_s: float,
    seq: int,
    robot: str,
    session: str | None,
    state: str,
    progress: float,
    phase: float,
    y_ref: Floats | None,
    y: Floats,
    q_ref: Floats | None,
    q: Floats,
    omega_deg: Floats,
    omega_min_deg: float,
    pair: tuple[int, int],
    det_jd: float,
    evader_active: bool,
    sing_pin: bool,
    wrench: Floats,
    f_eva: Floats,
    f_adm: Floats,
    tau: Floats,
    period_ms: float,
    jitter_ms: float,
    overruns: int,
    fault: str | None,
) -> StateMessage:
    """The state message of one tick from the core's values: arrays (or sequences) of floats, ``pair`` as
    limb indices 0-3."""
    return StateMessage(
        t_s,
        seq,
        robot,
        session,
        state,
        progress,
        phase,
        None if y_ref is None else _list(y_ref),
        _list(y),
        None if q_ref is None else _list(q_ref),
        _list(q),
        _list(omega_deg),
        omega_min_deg,
        (pair[0] + 1, pair[1] + 1),
        det_jd,
        evader_active,
        sing_pin,
        _list(wrench),
        _list(f_eva),
        _list(f_adm),
        _list(tau),
        period_ms,
        jitter_ms,
        overruns,
        fault,
    )


def event(kind: str, t_s: float, robot: str, session: str | None, text: str, **extra: Any) -> dict:
    """kinds: "state" (from, to), "fault" (cause), "evader_enter", "evader_exit", "log_gap"."""
    return {"v": SCHEMA_VERSION, "kind": kind, "t_s": t_s, "robot": robot, "session": session, "text": text, **extra}


def reply(ok: bool, state: str, reason: str | None = None, **extra: Any) -> dict:
    return {"v": SCHEMA_VERSION, "ok": ok, "reason": reason, "state": state, **extra}


def log_line(msg: StateMessage, seq: int) -> str:
    """One CSV line of the session log from a state message: LOG_FIELDS' columns in order, %.9g floats,
    booleans as 0/1, nan for a missing reference; t_s with fixed microseconds, since a core's clock counts
    from its host's boot and %.9g would blur the tick period after a few days."""
    vals: list[Any] = [seq, f"{msg.t_s:.6f}", msg.state]
    for name, n, optional in _LOG_REST:
        v = getattr(msg, name)
        if type(v) is list or type(v) is tuple:
            vals += v
        elif optional and v is None:
            vals += [math.nan] * n
        else:
            vals.append(int(v) if type(v) is bool else v)
    return ",".join(f"{v:.9g}" if isinstance(v, float) else str(v) for v in vals)


def log_head(line: str) -> tuple[int, str]:
    """(seq, state) of a session-log line, without parsing the rest (ValueError for a seq that is not
    an integer)."""
    cells = line.split(",", _LOG_STATE + 1)
    return int(cells[_LOG_SEQ]), cells[_LOG_STATE]
