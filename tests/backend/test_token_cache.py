"""The in-process token cache (``backend.token_cache``): the cache itself, then over HTTP on both databases:
revocation by logout and account changes through the API apply at once, a token deleted by another
database session stops working within ``TTL_S``, and a cached token's expiry is honoured."""

from __future__ import annotations

import time
from datetime import timedelta

import httpx
from sqlalchemy import delete

from backend import security
from backend.token_cache import TTL_S, Principal, TokenCache
from db.base import utcnow
from db.models import ApiToken
from tests.backend.conftest import client_for, unique

ALICE = Principal(1, "alice", "viewer", True, utcnow())
BOB = Principal(2, "bob", "therapist", True, utcnow())


def _later(s: float = 3600.0):
    return utcnow() + timedelta(seconds=s)


def test_cache_hits_then_lapses_after_its_ttl():
    cache = TokenCache(ttl_s=0.2)
    assert cache.get("d1") is None
    cache.put("d1", ALICE, _later(), cache.generation)
    assert cache.get("d1") is ALICE
    time.sleep(0.25)
    assert cache.get("d1") is None and len(cache) == 0


def test_cache_never_serves_an_expired_token():
    cache = TokenCache(ttl_s=60.0)
    cache.put("d1", ALICE, _later(0.1), cache.generation)
    assert cache.get("d1") is ALICE
    time.sleep(0.15)
    assert cache.get("d1") is None  # the token expired long before the entry would lapse
    cache.put("d2", ALICE, utcnow() - timedelta(seconds=1), cache.generation)
    assert cache.get("d2") is None


def test_forget_token_and_forget_user():
    cache = TokenCache()
    for digest, who in (("a1", ALICE), ("a2", ALICE), ("b1", BOB)):
        cache.put(digest, who, _later(), cache.generation)
    cache.forget_token("a1")
    assert cache.get("a1") is None and cache.get("a2") is ALICE
    cache.forget_user(ALICE.id)
    assert cache.get("a2") is None and cache.get("b1") is BOB


def test_a_lookup_that_raced_an_invalidation_is_not_cached():
    cache = TokenCache()
    generation = cache.generation  # a lookup reads the database...
    cache.forget_user(ALICE.id)  # ...while the account is changed (committed before this call)
    cache.put("a1", ALICE, _later(), generation)  # what it read may predate the change: dropped
    assert cache.get("a1") is None
    cache.put("a1", ALICE, _later(), cache.generation)
    assert cache.get("a1") is ALICE


def test_a_full_cache_drops_lapsed_entries_first_then_everything():
    cache = TokenCache(ttl_s=60.0, max_entries=3)
    cache.put("old", ALICE, _later(0.05), cache.generation)
    cache.put("b1", BOB, _later(), cache.generation)
    cache.put("b2", BOB, _later(), cache.generation)
    time.sleep(0.1)
    cache.put("b3", BOB, _later(), cache.generation)  # "old" has expired: it goes, the rest stay
    assert len(cache) == 3 and cache.get("b1") is BOB and cache.get("b3") is BOB
    cache.put("b4", BOB, _later(), cache.generation)  # none lapsed: all go, the new one stays
    assert len(cache) == 1 and cache.get("b4") is BOB


# ---- over HTTP (the module's server, on SQLite and on PostgreSQL)


def _cached(c: httpx.Client) -> dict:
    """/auth/me twice: the token is in the cache after the first."""
    for _ in range(2):
        r = c.get("/auth/me")
        assert r.status_code == 200, r.text
    return r.json()


def _account(admin: httpx.Client, role: str) -> tuple[str, int]:
    name = unique(f"cache-{role}")
    r = admin.post("/users", json={"name": name, "role": role, "password": "long-enough-pass"})
    assert r.status_code == 201, r.text
    return name, r.json()["id"]


def test_logout_revokes_a_cached_token_at_once(server, admin):
    name, _ = _account(admin, "viewer")
    with client_for(server, name, "long-enough-pass") as c:
        me = _cached(c)
        assert me["name"] == name and me["role"] == "viewer" and me["active"] is True and me["created_at"]
        assert c.post("/auth/logout").status_code == 204
        r = c.get("/auth/me")
        assert r.status_code == 401 and r.json()["detail"].startswith("token:")


def test_account_changes_through_the_api_apply_at_once(server, admin):
    name, user_id = _account(admin, "viewer")
    with client_for(server, name, "long-enough-pass") as c:
        _cached(c)
        body = {"code": unique("TC-"), "name": "Ana", "date_of_birth": "1961-04-30", "side": "left"}
        assert c.post("/patients", json=body).status_code == 403
        assert admin.patch(f"/users/{user_id}", json={"role": "therapist"}).status_code == 200
        assert c.get("/auth/me").status_code == 401  # a new role ends the account's tokens
    with client_for(server, name, "long-enough-pass") as c:
        assert _cached(c)["role"] == "therapist"
        r = c.post("/patients", json=body)  # the new role, and the audit names the cached account
        assert r.status_code == 201, r.text
        entry = admin.get("/audit", params={"entity": "patient", "entity_id": r.json()["id"]}).json()["data"][0]
        assert (entry["user_id"], entry["actor"], entry["action"]) == (user_id, name, "create")
        assert admin.patch(f"/users/{user_id}", json={"active": False}).status_code == 200
        assert c.get("/auth/me").status_code == 401


def test_a_token_deleted_by_another_session_stops_working_within_the_ttl(server, admin, server_db):
    name, _ = _account(admin, "viewer")
    with client_for(server, name, "long-enough-pass") as c:
        _cached(c)
        token = c.headers["Authorization"].removeprefix("Bearer ")
        with server_db() as db:  # as `genu admin` or any other process would
            db.execute(delete(ApiToken).where(ApiToken.token_hash == security.token_digest(token)))
            db.commit()
        deleted = time.monotonic()
        while (status := c.get("/auth/me").status_code) == 200:
            assert time.monotonic() - deleted < TTL_S + 1.0, "still accepted after the cache's TTL"
            time.sleep(0.1)
        assert status == 401
        assert c.get("/patients").status_code == 401


def test_a_cached_token_is_refused_once_it_expires(server, admin, server_db):
    """A token expiring while cached is refused from its expiry on, not when the entry lapses."""
    _, user_id = _account(admin, "viewer")
    token = security.new_token()
    lifetime_s = 3.0  # [s] long enough to look it up on a loaded machine, short of the cache's TTL
    assert lifetime_s < TTL_S
    with server_db() as db:
        now = utcnow()
        db.add(
            ApiToken(
                token_hash=security.token_digest(token),
                user_id=user_id,
                created_at=now,
                expires_at=now + timedelta(seconds=lifetime_s),
            )
        )
        db.commit()
    created = time.monotonic()
    with httpx.Client(base_url=f"{server.url}/api/v1", headers={"Authorization": f"Bearer {token}"}) as c:
        _cached(c)
        assert time.monotonic() - created < lifetime_s, "the token was looked up only after it had expired"
        time.sleep(max(0.0, lifetime_s + 0.2 - (time.monotonic() - created)))
        r = c.get("/auth/me")
        assert r.status_code == 401 and r.json()["detail"].startswith("token:")
        assert time.monotonic() - created < TTL_S  # refused before the entry would have lapsed
