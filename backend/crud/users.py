"""Accounts and tokens."""

from __future__ import annotations

from datetime import datetime, timedelta

from sqlalchemy import bindparam, delete, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend import security
from backend.crud import audit
from backend.crud.errors import Conflict, NotFound
from backend.token_cache import Principal
from db.base import utcnow
from db.models import ROLES, ApiToken, AuditEntry, User

FIELDS = ("name", "role", "active")  # what the audit keeps (never the hash)


def get_user(session: Session, user_id: int) -> User:
    user = session.get(User, user_id)
    if user is None:
        raise NotFound("user", user_id)
    return user


def list_users(session: Session, skip: int, limit: int) -> tuple[list[User], int]:
    count = session.scalar(select(func.count()).select_from(User)) or 0
    return list(session.scalars(select(User).order_by(User.id).offset(skip).limit(limit)).all()), count


def create_user(session: Session, actor: audit.Actor | None, name: str, role: str, password: str) -> User:
    """A new account; ``actor`` None means the command line. Raises Conflict on a taken name."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
    if session.scalar(select(User.id).where(User.name == name)) is not None:
        raise Conflict("name", "already used by another user")
    user = User(name=name, role=role, password_hash=security.hash_password(password), active=True)
    session.add(user)
    try:
        session.flush()
        audit.record(session, actor, "create", "user", user.id, None, audit.snapshot(user, FIELDS))
        session.commit()
    except IntegrityError:
        session.rollback()
        raise Conflict("name", "already used by another user") from None
    return user


def update_user(
    session: Session, actor: audit.Actor, user_id: int, changes: dict, actor_token: str | None = None
) -> User:
    """Change role, active and/or password. A new password, a new role or a deactivation revokes the
    account's tokens at once, but for ``actor_token`` (the digest of the token making the change) when the
    actor changes its own account. Conflict when it would leave no active admin."""
    user = get_user(session, user_id)
    before = audit.snapshot(user, FIELDS)
    stays_admin = changes.get("role", user.role) == "admin" and changes.get("active", user.active)
    if user.role == "admin" and user.active and not stays_admin:
        others = select(User.id).where(User.role == "admin", User.active.is_(True), User.id != user.id)
        if not session.scalars(others.with_for_update()).first():
            field = "active" if changes.get("active") is False else "role"
            raise Conflict(field, "the last active admin cannot be demoted or deactivated")
    revoke = "password" in changes or changes.get("role", user.role) != user.role or changes.get("active") is False
    if "password" in changes:
        user.password_hash = security.hash_password(changes.pop("password"))
    for k, v in changes.items():
        setattr(user, k, v)
    if revoke:
        tokens = delete(ApiToken).where(ApiToken.user_id == user.id)
        if actor_token is not None and actor.id == user.id:
            tokens = tokens.where(ApiToken.token_hash != actor_token)
        session.execute(tokens)
    audit.record(session, actor, "update", "user", user.id, before, audit.snapshot(user, FIELDS))
    session.commit()
    return user


def login(session: Session, name: str, password: str, ttl_s: int) -> tuple[str, ApiToken] | None:
    """A new token for valid, active credentials, else None. Audited as ``login`` (no secrets)."""
    user = session.scalar(select(User).where(User.name == name))
    ok = security.verify_password(password, user.password_hash if user else None)
    if user is None or not ok or not user.active:
        return None
    token = security.new_token()
    now = utcnow()
    row = ApiToken(
        token_hash=security.token_digest(token),
        user_id=user.id,
        created_at=now,
        expires_at=now + timedelta(seconds=ttl_s),
    )
    session.add(row)
    session.execute(delete(ApiToken).where(ApiToken.user_id == user.id, ApiToken.expires_at <= now))
    audit.record(session, user, "login", "user", user.id, None, None)
    session.commit()
    return token, row


def record_failed_login(session: Session, name: str, client: str, reason: str) -> None:
    """Audit a refused login as ``login_failed`` (actor: the name tried, cut to 64 characters; the account's
    id when one has that name), with the client's address and ``reason`` (credentials or throttled)."""
    user_id = session.scalar(select(User.id).where(User.name == name))
    session.add(
        AuditEntry(
            user_id=user_id,
            actor=name[:64],
            action="login_failed",
            entity="user",
            entity_id=user_id,
            before=None,
            after={"client": client, "reason": reason},
        )
    )
    session.commit()


def logout(session: Session, user: audit.Actor, token: str) -> None:
    """Revoke ``token`` (deleting its row). Audited as ``logout``."""
    session.execute(
        delete(ApiToken).where(ApiToken.token_hash == security.token_digest(token), ApiToken.user_id == user.id)
    )
    audit.record(session, user, "logout", "user", user.id, None, None)
    session.commit()


def user_for_token(session: Session, token: str) -> User | None:
    """The active user holding this unexpired token, else None."""
    row = session.scalar(select(ApiToken).where(ApiToken.token_hash == security.token_digest(token)))
    if row is None or row.expires_at <= utcnow() or not row.user.active:
        return None
    return row.user


# built once: its SQL (and cache key) is computed once, not per request
_ACCOUNT_FOR_DIGEST = (
    select(User.id, User.name, User.role, User.active, User.created_at, ApiToken.expires_at)
    .join(User, ApiToken.user_id == User.id)
    .where(ApiToken.token_hash == bindparam("digest"))
)


def account_for_digest(session: Session, digest: str) -> tuple[Principal, datetime] | None:
    """``user_for_token`` by the token's digest, as a plain ``Principal`` and the token's expiry (for the
    token cache); None for an unknown or expired token or an inactive account."""
    row = session.execute(_ACCOUNT_FOR_DIGEST, {"digest": digest}).first()
    if row is None or row.expires_at <= utcnow() or not row.active:
        return None
    return Principal(row.id, row.name, row.role, row.active, row.created_at), row.expires_at
