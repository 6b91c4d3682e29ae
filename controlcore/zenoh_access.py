"""Who may talk to a control core over Zenoh: the clinic's identities, their credentials and the access rules.

Zenoh 1.x enforces both in the listening session itself (facts in shared/spec/protocols.md §3): a session that
listens with ``transport/auth/usrpwd`` and a dictionary file refuses to open a link to anyone without one of its
user:password pairs, and ``access_control`` (default deny) filters every message on every link by the user
name the link authenticated with.  So the listener (the core under ``genu up``, the router in docker-compose)
carries the dictionary and the rules; every other side carries only its own user:password.

Identities and what each may do on one robot's keys ``genu/<robot>/...`` (``controlcore.wire``):

| identity | keys it may query or subscribe to, and get replies and publications on |
|---|---|
| ``backend`` (the clinic service) | every ``cmd/<verb>``, ``log/<session>``; ``state``, ``events``, ``alive`` |
| ``bedside`` (``genu estop``) | ``cmd/estop``, ``cmd/status`` |
| ``viewer`` (the 3D view) | ``state`` |
| ``core`` (a core that is a router's client) | provides the backend's keys (a router's rules only) |

Anything else is denied: a query the rules refuse is dropped without a reply (the caller sees a timeout
with no answer), a publication on a core's keys from anyone but the core never arrives.

Credentials: one folder (mode 700) with ``users`` (the dictionary: one ``user:password`` line per identity,
for the listener) and one file per identity holding its own line (for the connecting side).  Every file is
mode 600; passwords are 32 random URL-safe characters (``secrets``).
"""

from __future__ import annotations

import json
import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

import zenoh

__all__ = [
    "CLIENT_IDENTITIES",
    "Credential",
    "CredentialError",
    "acl",
    "authenticate",
    "ensure_credentials",
    "is_private",
    "protect",
]

# the identities genu up creates (its core listens: no core identity needed); a router adds "core"
CLIENT_IDENTITIES = ("backend", "viewer", "bedside")
IDENTITIES = (*CLIENT_IDENTITIES, "core")
USERS_FILE = "users"

# a link asks with these messages and gets the others back (Zenoh's access_control message names)
ASKS = ["query", "declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
GETS = ["reply", "put", "declare_queryable", "liveliness_token"]


class CredentialError(ValueError):
    """A credentials file that is missing, unreadable or not ``user:password``."""


@dataclass(frozen=True)
class Credential:
    user: str
    password: str

    @classmethod
    def read(cls, path: Path) -> Credential:
        """The one ``user:password`` line of ``path``."""
        try:
            text = Path(path).read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise CredentialError(f"cannot read the Zenoh credentials {path}: {exc.strerror}") from None
        user, sep, password = text.partition(":")
        if not sep or not user or not password or "\n" in text:
            raise CredentialError(f"the Zenoh credentials {path} must hold one line user:password")
        return cls(user, password)

    def line(self) -> str:
        return f"{self.user}:{self.password}\n"


def _keys(identity: str, robot: str) -> list[str]:
    base = f"genu/{robot}"
    if identity in ("backend", "core"):
        return [f"{base}/cmd/*", f"{base}/log/*", f"{base}/state", f"{base}/events", f"{base}/alive"]
    if identity == "bedside":
        return [f"{base}/cmd/estop", f"{base}/cmd/status"]
    if identity == "viewer":
        return [f"{base}/state"]
    raise ValueError(f"unknown Zenoh identity {identity!r}")


def acl(robot: str = "*", *, router: bool = False) -> dict:
    """The ``access_control`` section for the session that the clinic's services connect to.

    A core listening for its own robot (``router`` False): each identity's links may bring in what the
    identity asks and carry out what it gets.  A router (``robot`` "*" for every robot): the same, plus the
    ``core`` identity's links, which bring in what the others get (publications, replies, queryables) and
    carry out what they ask."""
    rules, subjects, policies = [], [], []
    clients = CLIENT_IDENTITIES
    for ident in clients:
        keys = _keys(ident, robot)
        rules += [
            {"id": f"{ident}-asks", "messages": ASKS, "flows": ["ingress"], "permission": "allow", "key_exprs": keys},
            {"id": f"{ident}-gets", "messages": GETS, "flows": ["egress"], "permission": "allow", "key_exprs": keys},
        ]
    idents = list(clients)
    if router:
        keys = _keys("core", robot)
        rules += [
            {"id": "core-provides", "messages": GETS, "flows": ["ingress"], "permission": "allow", "key_exprs": keys},
            {"id": "core-serves", "messages": ASKS, "flows": ["egress"], "permission": "allow", "key_exprs": keys},
        ]
        idents.append("core")
    for ident in idents:
        subjects.append({"id": ident, "usernames": [ident]})
        names = ["core-provides", "core-serves"] if ident == "core" else [f"{ident}-asks", f"{ident}-gets"]
        policies.append({"id": ident, "rules": names, "subjects": [ident]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def protect(cfg: zenoh.Config, users_file: Path, robot: str = "*", *, router: bool = False) -> None:
    """Make ``cfg`` (a core or a router that listens) refuse links without a user:password of
    ``users_file`` and apply the clinic's rules (``acl``) for ``robot``."""
    users_file = Path(users_file)
    if not users_file.is_file():
        raise CredentialError(f"no Zenoh users file at {users_file}")
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(users_file.resolve())))
    cfg.insert_json5("access_control", json.dumps(acl(robot, router=router)))


def authenticate(cfg: zenoh.Config, credential_file: Path) -> Credential:
    """Make ``cfg`` (a side that connects) open its links as the user of ``credential_file``."""
    cred = Credential.read(credential_file)
    cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(cred.user))
    cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(cred.password))
    return cred


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(path, 0o600)  # an existing file keeps its mode through O_CREAT


def ensure_credentials(folder: Path, identities: tuple[str, ...] = CLIENT_IDENTITIES) -> Path:
    """Create (on first run) or complete the credentials folder: one random password per identity, the
    dictionary ``users`` rebuilt from every identity file in the folder.  Existing passwords are kept; modes are set to
    700 (folder) and 600 (files) every time.  Returns the folder."""
    folder = Path(folder)
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    creds = []
    for ident in IDENTITIES:
        path = folder / ident
        if ident not in identities and not path.exists():
            continue
        if path.exists():
            cred = Credential.read(path)
            os.chmod(path, 0o600)
        else:
            cred = Credential(ident, secrets.token_urlsafe(24))
            _write_private(path, cred.line())
        creds.append(cred)
    users = "".join(c.line() for c in creds)
    upath = folder / USERS_FILE
    if not upath.exists() or upath.read_text(encoding="utf-8") != users:
        _write_private(upath, users)
    return folder


def is_private(path: Path) -> bool:
    """No access for group or others (the files' and the folder's modes as ensure_credentials sets them)."""
    return stat.S_IMODE(Path(path).stat().st_mode) & 0o077 == 0
