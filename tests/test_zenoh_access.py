"""Only the clinic's identities reach a core: a real core (simulated robot) listening on loopback with the clinic's
credentials and access rules, tried by Zenoh sessions without credentials, with a wrong password, and as the
viewer and the bedside identity, each on every verb and on the log queryable, while the backend runs a session.

Every attempt is counted: a session that cannot open (authentication refused), or a query that gets no reply
(the access rules dropped it: Zenoh answers a denied query with nothing, not an error). That none reached the
core is checked on the core itself: its state, session and event stream are unchanged by the attempts (each
verb tried would have left a trace: load a new session, pause, stop or e-stop the running one, or a reply)."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import zenoh

from controlcore import wire
from controlcore.service import CoreService, ServiceConfig, zenoh_config
from controlcore.tables import lab_table
from controlcore.zenoh_access import Credential, CredentialError, acl, ensure_credentials
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec
from tests.test_cli import GENU, assert_usage_error
from tests.test_service import free_port

T1 = lab_table("T1")
ROBOT = "aclbot"
TARGETS = [f"genu/{ROBOT}/cmd/{verb}" for verb in wire.COMMANDS] + [f"genu/{ROBOT}/log/s-acl"]
FORGED = b'{"forged": true}'
DENIED_WAIT_S = 0.5  # a denied query's caller hears nothing: it waits its timeout


def mode_of(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_credentials_are_created_private_on_first_run_and_kept_afterwards(tmp_path):
    folder = ensure_credentials(tmp_path / "data" / "zenoh")
    assert mode_of(folder) == 0o700
    files = sorted(p.name for p in folder.iterdir())
    assert files == ["backend", "bedside", "users", "viewer"]
    assert all(mode_of(folder / f) == 0o600 for f in files)
    creds = {f: Credential.read(folder / f) for f in ("backend", "bedside", "viewer")}
    assert {c.user for c in creds.values()} == {"backend", "bedside", "viewer"}
    assert len({c.password for c in creds.values()}) == 3 and all(len(c.password) == 32 for c in creds.values())
    assert sorted((folder / "users").read_text().splitlines()) == sorted(c.line().strip() for c in creds.values())

    os.chmod(folder / "viewer", 0o644)  # loosened by hand: the next run tightens it and keeps the password
    os.chmod(folder, 0o755)
    again = ensure_credentials(folder, ("backend", "viewer", "bedside", "core"))
    assert mode_of(again / "viewer") == 0o600 and mode_of(again) == 0o700
    assert Credential.read(again / "viewer") == creds["viewer"]
    assert len((again / "users").read_text().splitlines()) == 4  # a lab's core identity, for a router

    (folder / "viewer").write_text("no colon here\n")
    with pytest.raises(CredentialError, match="user:password"):
        Credential.read(folder / "viewer")
    with pytest.raises(CredentialError, match="cannot read"):
        Credential.read(folder / "missing")


def test_the_rules_name_each_identity_and_deny_the_rest():
    rules = acl("r1")
    assert rules["enabled"] and rules["default_permission"] == "deny"
    keys = {r["id"]: set(r["key_exprs"]) for r in rules["rules"]}
    assert keys["viewer-asks"] == keys["viewer-gets"] == {"genu/r1/state"}
    assert keys["bedside-asks"] == {"genu/r1/cmd/estop", "genu/r1/cmd/status"}
    assert {"genu/r1/cmd/*", "genu/r1/log/*"} <= keys["backend-asks"]
    assert not any(k.startswith("core") for k in keys)
    routed = acl("*", router=True)
    assert {p["id"] for p in routed["policies"]} == {"backend", "bedside", "viewer", "core"}


class Watch:
    """The backend's view of the core: its session, and every state and event message it publishes."""

    def __init__(self, z: zenoh.Session) -> None:
        self.z = z
        self.states: list[dict] = []
        self.events: list[dict] = []
        self.lock = threading.Lock()
        z.declare_subscriber(f"genu/{ROBOT}/state", lambda s: self._add(self.states, s))
        z.declare_subscriber(f"genu/{ROBOT}/events", lambda s: self._add(self.events, s))

    def _add(self, into: list, sample: zenoh.Sample) -> None:
        with self.lock:
            into.append(json.loads(sample.payload.to_bytes()))

    def cmd(self, verb: str, payload: dict | None = None) -> dict:
        body = None if payload is None else json.dumps(payload)
        replies = [r for r in self.z.get(f"genu/{ROBOT}/cmd/{verb}", payload=body, timeout=5.0) if r.ok is not None]
        assert len(replies) == 1, f"the backend got {len(replies)} replies to {verb}"
        return json.loads(replies[0].ok.payload.to_bytes())


@pytest.fixture
def core(tmp_path):
    creds = ensure_credentials(tmp_path / "zenoh")
    port = free_port()
    robot = SimRobot(T1[0], PatientSpec(), seed=1)
    service = CoreService(
        robot,
        ServiceConfig(robot=ROBOT, log_dir=tmp_path / "logs"),
        zenoh_config(listen=[f"tcp/127.0.0.1:{port}"], users=creds / "users", robot=ROBOT),
        advance=robot.advance,
        clock=lambda: robot.time_s,
    )
    service.start()
    yield service, creds, f"tcp/127.0.0.1:{port}"
    service.close()


def session(endpoint: str, mode: str, creds: Path | None = None, user: str | None = None, pw: str | None = None):
    cfg = zenoh_config(mode=mode, connect=[endpoint], credentials=creds)
    if user is not None:
        cfg.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": pw}))
    return zenoh.open(cfg)


def attempt_all(z: zenoh.Session, targets: list[str]) -> Counter:
    """Every target queried at once (a load carries a valid request); counts replies per target."""
    load = json.dumps({"session": "s-intruder", "profile": T1[:300].tolist()})
    pending = {t: z.get(t, payload=load if t.endswith("/load") else None, timeout=DENIED_WAIT_S) for t in targets}
    return Counter({t: sum(1 for r in h if r.ok is not None) for t, h in pending.items()})


def test_no_one_but_the_clinic_reaches_the_core_and_every_refusal_is_counted(core):
    service, creds, endpoint = core
    backend = session(endpoint, "client", creds / "backend")
    watch = Watch(backend)
    try:
        assert watch.cmd("load", {"session": "s-acl", "profile": T1[:3000].tolist()})["ok"]
        assert watch.cmd("start")["ok"]
        deadline = time.monotonic() + 10
        while not (watch.states and watch.states[-1]["state"] == "running") and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.3)  # a second of log on disk for the log queryable to serve
        with watch.lock:
            events_before = len(watch.events)
        refused: Counter = Counter()
        attempts: Counter = Counter()

        # no credentials, and the backend's user name with a wrong password: no session opens at all, one
        # client per target, and a peer once (a peer's refused open takes 0.5 s)
        wrong = {"user": "backend", "pw": "not-the-password"}
        for who, kwargs in (("none", {}), ("wrong", wrong)):
            for mode, targets in (("client", TARGETS), ("peer", TARGETS[:1])):
                for target in targets:
                    attempts[who] += 1
                    try:
                        z = session(endpoint, mode, **kwargs)
                    except zenoh.ZError:
                        refused[who] += 1
                    else:  # authentication let it in: refused only if the core did not answer
                        replies = attempt_all(z, [target])
                        z.close()
                        refused[who] += replies[target] == 0

        # authenticated as the viewer (as a client, whose queries go to the core whatever it declared, and as
        # a peer) and as the bedside: every target outside their rules gets no reply
        outside = {"viewer": TARGETS, "bedside": [t for t in TARGETS if not t.endswith(("/estop", "/status"))]}
        viewer_states: list[bytes] = []
        for who, targets in outside.items():
            for mode in ("client", "peer"):
                z = session(endpoint, mode, creds / who)
                if who == "viewer":
                    z.declare_subscriber(f"genu/{ROBOT}/state", lambda s: viewer_states.append(s.payload.to_bytes()))
                    z.declare_subscriber(f"genu/{ROBOT}/events", lambda s: viewer_states.append(b"event"))
                time.sleep(0.2)  # declarations exchanged: a peer's query would go wherever a queryable is
                replies = attempt_all(z, targets)
                z.put(f"genu/{ROBOT}/state", FORGED)  # a publication on the core's key
                time.sleep(0.2)
                z.close()
                attempts[who] += len(targets)
                refused[who] += sum(1 for t in targets if replies[t] == 0)

        assert attempts == {"none": 9, "wrong": 9, "viewer": 16, "bedside": 12}
        assert refused == attempts, f"refused {dict(refused)} of {dict(attempts)}"
        # ... and nothing reached the core: still running the same session, no event since, no forged state
        status = watch.cmd("status")
        assert status["ok"] and status["state"] == "running" and status["session"] == "s-acl"
        with watch.lock:
            assert len(watch.events) == events_before, watch.events[events_before:]
            assert not any("forged" in s for s in watch.states)
        assert service.state == "running" and service.session == "s-acl"
        # the viewer identity did get the state stream, and only that (besides its own forgery, delivered locally)
        from_core = [p for p in viewer_states if p != FORGED]
        assert len(from_core) > 20 and b"event" not in from_core
        assert all(json.loads(p)["robot"] == ROBOT for p in from_core)

        # the backend reads the log; the bedside's e-stop and status are the two verbs it may send
        log = [r for r in backend.get(f"genu/{ROBOT}/log/s-acl", timeout=5.0) if r.ok is not None]
        assert len(log) == 1 and json.loads(log[0].ok.payload.to_bytes())["ok"]
        bedside = session(endpoint, "client", creds / "bedside")
        try:
            replies = [r for r in bedside.get(f"genu/{ROBOT}/cmd/estop", timeout=5.0) if r.ok is not None]
            assert len(replies) == 1 and json.loads(replies[0].ok.payload.to_bytes())["estop"] is True
        finally:
            bedside.close()
        assert watch.cmd("status")["state"] == "stopped"
    finally:
        backend.close()


def estop(endpoint: str, *extra: str, env: dict | None = None) -> subprocess.CompletedProcess[str]:
    argv = [GENU, "estop", "--robot", ROBOT, "--connect", endpoint, "--timeout", "2", *extra]
    return subprocess.run(argv, capture_output=True, text=True, timeout=30, env=env)


def test_genu_estop_reaches_the_core_as_the_bedside_and_says_so_when_it_cannot(core, tmp_path):
    service, creds, endpoint = core
    assert service.state == "idle"
    wrong = tmp_path / "wrong"
    wrong.write_text("bedside:not-the-password\n")
    for extra, reason in (
        (("--zenoh-credentials", str(wrong)), "no connection"),  # refused at authentication
        (("--zenoh-credentials", str(creds / "viewer"), "--timeout", "0.5"), "no reply"),  # denied by the rules
    ):
        res = estop(endpoint, *extra)
        assert res.returncode == 1 and res.stderr.count("\n") == 1 and reason in res.stderr, res
    res = estop(f"tcp/127.0.0.1:{free_port()}", "--zenoh-credentials", str(creds / "bedside"))
    assert res.returncode == 1 and "cannot reach" in res.stderr and "Traceback" not in res.stderr, res
    assert service.state == "idle"  # none of those reached it

    assert_usage_error(estop(endpoint, "--zenoh-credentials", str(tmp_path / "missing")), "cannot read")
    res = subprocess.run([GENU, "estop", "--robot", "a/b"], capture_output=True, text=True, timeout=30)
    assert_usage_error(res, "robot id")

    env = {k: v for k, v in os.environ.items() if k != "GENU_ZENOH_CREDENTIALS"}
    res = estop(endpoint, env=env | {"GENU_ZENOH_CREDENTIALS": str(creds / "bedside")})
    assert res.returncode == 0 and f"robot {ROBOT} braked, state stopped" in res.stdout, res
    assert service.state == "stopped" and service.estop_latencies_s


def test_through_a_router_the_same_identities_hold_and_only_a_core_may_serve(tmp_path):
    """docker-compose's topology: the router admits and filters, the core is its client as the core identity."""
    creds = ensure_credentials(tmp_path / "zenoh", ("backend", "viewer", "bedside", "core"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(zenoh_config(mode="router", listen=[endpoint], users=creds / "users"))
    robot = SimRobot(T1[0], PatientSpec(), seed=1)
    service = CoreService(
        robot,
        ServiceConfig(robot=ROBOT, log_dir=tmp_path / "logs"),
        zenoh_config(mode="client", connect=[endpoint], credentials=creds / "core"),
        advance=robot.advance,
        clock=lambda: robot.time_s,
    )
    service.start()
    opened = [session(endpoint, "client", creds / who) for who in ("backend", "viewer", "bedside")]
    backend, viewer, bedside = opened
    try:
        watch = Watch(backend)
        viewer_states: list[bytes] = []
        viewer.declare_subscriber(f"genu/{ROBOT}/state", lambda s: viewer_states.append(s.payload.to_bytes()))
        assert watch.cmd("status")["state"] == "idle"
        # the viewer posing as another robot's core: its queryable is never declared to the backend
        viewer.declare_queryable(f"genu/{ROBOT}2/cmd/status", lambda q: q.reply(q.key_expr, b"{}"))
        time.sleep(0.3)
        assert attempt_all(viewer, TARGETS) == Counter(dict.fromkeys(TARGETS, 0))
        assert attempt_all(bedside, TARGETS[:-1]) == Counter(
            {t: int(t.endswith(("/estop", "/status"))) for t in TARGETS[:-1]}
        )
        assert attempt_all(backend, [f"genu/{ROBOT}2/cmd/status"]) == Counter({f"genu/{ROBOT}2/cmd/status": 0})
        assert service.state == "stopped"  # by the bedside's e-stop, the one command of the lot that may pass
        assert viewer_states and watch.states
    finally:
        for z in opened:
            z.close()
        service.close()
        router.close()
