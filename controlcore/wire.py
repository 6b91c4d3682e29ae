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
Units are SI (m, rad, N, N·m, s) except angles named ``_deg`` (Omega, the paper's degrees) and loop
figures named ``_ms``.  Limb numbers in ``pair`` are 1-4.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # numpy arrays are welcome where floats are (state_message lists them); no import at run time
    import numpy as np
    from numpy.typing import NDArray

    Floats = Sequence[float] | NDArray[np.float64]

__all__ = [
    "COMMANDS",
    "LOG_COLUMNS",
    "SCHEMA_VERSION",
    "WireError",
    "decode",
    "encode",
    "event",
    "keys",
    "log_line",
    "reply",
    "state_message",
]

SCHEMA_VERSION = 1
COMMANDS = ("load", "start", "pause", "resume", "stop", "estop", "status")

# One line per tick of a session in the session log, in this order (the flight recorder's columns).
LOG_COLUMNS = (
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


def encode(obj: dict) -> bytes:
    """Compact JSON; non-finite floats become null (JSON has no NaN)."""
    return json.dumps({k: _clean(v) for k, v in obj.items()}, separators=(",", ":"), allow_nan=False).encode()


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
) -> dict:
    """The state publication: everything a live view and a recorder need from one tick."""
    return {
        "v": SCHEMA_VERSION,
        "t_s": t_s,
        "seq": seq,
        "robot": robot,
        "session": session,
        "state": state,
        "progress": progress,
        "phase": phase,
        "y_ref": None if y_ref is None else _list(y_ref),
        "y": _list(y),
        "q_ref": None if q_ref is None else _list(q_ref),
        "q": _list(q),
        "omega_deg": _list(omega_deg),
        "omega_min_deg": omega_min_deg,
        "pair": [pair[0] + 1, pair[1] + 1],
        "det_jd": det_jd,
        "evader_active": evader_active,
        "sing_pin": sing_pin,
        "wrench": _list(wrench),
        "f_eva": _list(f_eva),
        "f_adm": _list(f_adm),
        "tau": _list(tau),
        "period_ms": period_ms,
        "jitter_ms": jitter_ms,
        "overruns": overruns,
        "fault": fault,
    }


def event(kind: str, t_s: float, robot: str, session: str | None, text: str, **extra: Any) -> dict:
    """kinds: "state" (from, to), "fault" (cause), "evader_enter", "evader_exit", "log_gap"."""
    return {"v": SCHEMA_VERSION, "kind": kind, "t_s": t_s, "robot": robot, "session": session, "text": text, **extra}


def reply(ok: bool, state: str, reason: str | None = None, **extra: Any) -> dict:
    return {"v": SCHEMA_VERSION, "ok": ok, "reason": reason, "state": state, **extra}


def log_line(msg: dict, seq: int) -> str:
    """One CSV line of the session log from a state message (LOG_COLUMNS order, %.9g floats; t_s with
    fixed microseconds, since a core's clock counts from its host's boot and %.9g would blur the tick
    period after a few days)."""
    vals: list[Any] = [seq, f"{msg['t_s']:.6f}", msg["state"], msg["progress"]]
    vals += msg["y_ref"] or [math.nan] * 4
    vals += msg["y"]
    vals += msg["q_ref"] or [math.nan] * 4
    vals += msg["q"]
    vals += msg["omega_deg"]
    vals += [msg["omega_min_deg"], msg["pair"][0], msg["pair"][1], msg["det_jd"]]
    vals += [int(msg["evader_active"]), int(msg["sing_pin"])]
    vals += msg["wrench"] + msg["f_eva"] + msg["f_adm"] + msg["tau"]
    return ",".join(f"{v:.9g}" if isinstance(v, float) else str(v) for v in vals)
