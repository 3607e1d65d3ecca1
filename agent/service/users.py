"""The service's users: roles, argon2 password hashes, bearer tokens.

Roles, each with what it may do (an admin may do everything):

=========  ==============================================================
viewer     read plans, runs, models, schedules, health
operator   + run the gate, approve a plan, start and stop a run
engineer   + run the gate, add and remove schedules
admin      everything, and the users
=========  ==============================================================

Passwords are hashed with argon2 (``argon2-cffi``); tokens are random (32 bytes), and
only their SHA-256 is stored, with an expiry. On the first start with no users, an
``admin`` with a random password is created and the password written once to
``DATA_DIR/service/admin-password`` (mode 0600): only that path is ever printed.
"""

from __future__ import annotations

import enum
import hashlib
import os
import secrets
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from agent.errors import ConfigError
from agent.service.schema import TokenRow, UserRow, as_utc

__all__ = [
    "Role",
    "User",
    "add_user",
    "authenticate",
    "ensure_admin",
    "issue_token",
    "user_for_token",
]

_HASHER = PasswordHasher()
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-@ ")


class Role(enum.StrEnum):
    """What a user may do."""

    VIEWER = "viewer"
    OPERATOR = "operator"
    ENGINEER = "engineer"
    ADMIN = "admin"


@dataclass(frozen=True)
class User:
    """An authenticated user."""

    id: int
    name: str
    role: Role


def _check_new(name: str, password: str) -> None:
    if not name.strip() or len(name) > 80 or not set(name) <= _NAME_CHARS:
        raise ConfigError("users", "name", name, "1 to 80 letters, digits, spaces or ._-@")
    if len(password) < 8:
        raise ConfigError("users", "password", "(hidden)", "at least 8 characters")


def add_user(session: Session, name: str, role: Role, password: str) -> User:
    """A new user with this password (hashed) and role.

    Raises
    ------
    ConfigError
        A bad name, a short password, or a name already taken.
    """
    _check_new(name, password)
    if session.scalar(select(UserRow).where(UserRow.name == name)) is not None:
        raise ConfigError("users", "name", name, "already taken")
    row = UserRow(
        name=name, role=role.value, password_hash=_HASHER.hash(password), created_at=_now()
    )
    session.add(row)
    session.flush()
    return User(row.id, row.name, Role(row.role))


def authenticate(session: Session, name: str, password: str) -> User | None:
    """The user, if the password is theirs."""
    row = session.scalar(select(UserRow).where(UserRow.name == name))
    if row is None:
        _HASHER.hash(password)  # the same work as a real check: no timing tells
        return None
    try:
        _HASHER.verify(row.password_hash, password)
    except (VerificationError, InvalidHashError):
        return None
    if _HASHER.check_needs_rehash(row.password_hash):
        row.password_hash = _HASHER.hash(password)
    return User(row.id, row.name, Role(row.role))


def issue_token(session: Session, user: User, ttl_s: float) -> str:
    """A new bearer token for ``user``, valid ``ttl_s`` seconds (expired ones go)."""
    now = _now()
    session.execute(delete(TokenRow).where(TokenRow.expires_at < now))
    token = secrets.token_urlsafe(32)
    session.add(
        TokenRow(digest=_digest(token), user_id=user.id, expires_at=now + timedelta(seconds=ttl_s))
    )
    return token


def user_for_token(session: Session, token: str) -> User | None:
    """The user a token belongs to, while it is valid."""
    row = session.get(TokenRow, _digest(token))
    if row is None or as_utc(row.expires_at) <= _now():
        return None
    user = session.get(UserRow, row.user_id)
    return None if user is None else User(user.id, user.name, Role(user.role))


def ensure_admin(session: Session, service_dir: Path) -> Path | None:
    """On a first start (no users), create ``admin`` with a random password written to
    ``service_dir/admin-password`` (0600); returns that path, or ``None`` when users exist."""
    if session.scalar(select(UserRow.id).limit(1)) is not None:
        return None
    password = secrets.token_urlsafe(18)
    service_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
    path = service_dir / "admin-password"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, (password + "\n").encode())
    finally:
        os.close(fd)
    add_user(session, "admin", Role.ADMIN, password)
    return path


def _digest(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def _now() -> datetime:
    return datetime.now(UTC)
