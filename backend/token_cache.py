"""An in-process cache of bearer-token lookups: a request with a recently seen token costs no database query.

The API is one process by design, so every revocation it makes itself is applied to the cache at once:
logout drops the token, a user update (role, deactivation, password) drops all of the account's tokens.
A change made by another process (``genu admin``, or anything else writing the database: a token row
deleted, an account deactivated) is seen within ``TTL_S``, when the entry lapses and the token is looked up
again. An entry never outlives its token's expiry. Unknown tokens are not cached (each costs a lookup, as
before), so random tokens cannot fill the cache.

Entries hold a ``Principal``, a plain copy of the account's public fields, not an ORM instance: it belongs
to no session, so requests may share it across threads.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from datetime import datetime

from db.base import utcnow

TTL_S = 5.0
"""Longest time a cached lookup is trusted [s]: how late a revocation made outside this process takes effect."""
MAX_ENTRIES = 10_000
"""Entries kept at most; when full, lapsed entries are dropped, and if none had lapsed, all of them."""


@dataclass(frozen=True, slots=True)
class Principal:
    """The account holding a token, as the routes and the audit read it (``user.id``, ``user.name``,
    ``user.role``; ``/auth/me`` shows all five fields)."""

    id: int
    name: str
    role: str
    active: bool
    created_at: datetime


class TokenCache:
    """token digest -> (Principal, token expiry, monotonic time the entry lapses). Thread-safe."""

    def __init__(self, ttl_s: float = TTL_S, max_entries: int = MAX_ENTRIES) -> None:
        self.ttl_s = ttl_s
        self.max_entries = max_entries
        self._entries: dict[str, tuple[Principal, datetime, float]] = {}
        self._lock = threading.Lock()
        self._generation = 0  # bumped by every invalidation (see put)

    @property
    def generation(self) -> int:
        """Read before a database lookup and pass to ``put``."""
        return self._generation

    def get(self, digest: str) -> Principal | None:
        """The cached account for ``digest``, or None (unknown, lapsed or expired: look it up)."""
        entry = self._entries.get(digest)
        if entry is None:
            return None
        principal, expires_at, lapses_at = entry
        if time.monotonic() >= lapses_at or expires_at <= utcnow():
            with self._lock:
                if self._entries.get(digest) is entry:
                    del self._entries[digest]
            return None
        return principal

    def put(self, digest: str, principal: Principal, expires_at: datetime, generation: int) -> None:
        """Cache a lookup made after reading ``generation``; dropped if an invalidation ran since, as the
        lookup may have read the database before that revocation was committed."""
        with self._lock:
            if generation != self._generation:
                return
            if len(self._entries) >= self.max_entries:
                self._prune()
            self._entries[digest] = (principal, expires_at, time.monotonic() + self.ttl_s)

    def forget_token(self, digest: str) -> None:
        with self._lock:
            self._generation += 1
            self._entries.pop(digest, None)

    def forget_user(self, user_id: int) -> None:
        """Drop every token of account ``user_id`` (after a change to the account)."""
        with self._lock:
            self._generation += 1
            for digest in [d for d, e in self._entries.items() if e[0].id == user_id]:
                del self._entries[digest]

    def clear(self) -> None:
        with self._lock:
            self._generation += 1
            self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)

    def _prune(self) -> None:
        now, wall = time.monotonic(), utcnow()
        for digest in [d for d, (_, exp, lapse) in self._entries.items() if lapse <= now or exp <= wall]:
            del self._entries[digest]
        if len(self._entries) >= self.max_entries:
            self._entries.clear()
