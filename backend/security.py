"""Passwords (argon2id) and bearer tokens.

Tokens are opaque: 32 random bytes (``secrets.token_urlsafe``) given to the client once; the database keeps
only their SHA-256, with an expiry (``Settings.token_ttl_s``). So no signing secret needs managing, a
database leak reveals no usable token, and a token can be revoked by deleting its row (the API, which caches
lookups for a few seconds, sees a row deleted by another process within ``backend.token_cache.TTL_S``).
"""

from __future__ import annotations

import hashlib
import secrets

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError

_hasher = PasswordHasher()
_DUMMY_HASH = _hasher.hash("genu-dummy-password")


def hash_password(password: str) -> str:
    """An argon2id PHC string (salted, with its parameters)."""
    return _hasher.hash(password)


def verify_password(password: str, password_hash: str | None) -> bool:
    """True when ``password`` matches; with ``None`` (no such user) a dummy hash is checked, same cost."""
    try:
        return _hasher.verify(password_hash or _DUMMY_HASH, password) and password_hash is not None
    except (VerificationError, InvalidHashError):
        return False


def new_token() -> str:
    """A fresh bearer token for the client (about 43 URL-safe characters)."""
    return secrets.token_urlsafe(32)


def token_digest(token: str) -> str:
    """What the database stores for ``token``: its SHA-256, in hex."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()
