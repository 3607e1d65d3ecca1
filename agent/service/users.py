"""The service's users: roles, argon2 password hashes, bearer tokens.

Roles, each with what it may do (an admin may do everything):

=========  ==============================================================
viewer     read plans, runs, models, schedules, health
operator   + run the gate, approve a plan, start and stop a run
engineer   + run the gate, add and remove schedules
admin      everything, and the users
=========  ==============================================================

Names are NFKC-normalised (``ａｌｉｃｅ`` is ``alice``) and refused with spaces around
them or control characters in them. New and changed passwords must pass
:func:`~agent.service.passwords.check_password` (12 characters or more, not a common
one); a password set before that rule still signs in. Passwords are hashed with argon2
(``argon2-cffi``); tokens are random (32 bytes), and only their SHA-256 is stored, with
an expiry. A token is good while its row exists, has not expired and its user exists:
it is looked up on every request, with the user's role as it is now. Signing out
deletes the token's row; a new password or removing the user deletes all of theirs.
There is always one admin left: the last is neither removed nor demoted.

On the first start with no users, an ``admin`` with a random password is created and
the password written once to ``DATA_DIR/service/admin-password`` (mode 0600): only that
path is ever printed.
"""

from __future__ import annotations

import enum
import hashlib
import os
import secrets
import unicodedata
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from agent.errors import ConfigError
from agent.service.passwords import check_password
from agent.service.schema import TokenRow, UserRow, as_utc

__all__ = [
    "LastAdminError",
    "Role",
    "UnknownUserError",
    "User",
    "UserEntry",
    "add_user",
    "authenticate",
    "clean_name",
    "ensure_admin",
    "issue_token",
    "list_users",
    "remove_user",
    "revoke_token",
    "set_password",
    "set_role",
    "token_digest",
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


@dataclass(frozen=True)
class UserEntry:
    """A user as an admin lists them.

    Attributes
    ----------
    name, role
        Who, and what they may do.
    created_at
        When the user was added, UTC.
    tokens
        How many of their tokens are good now (signed in somewhere).
    """

    name: str
    role: Role
    created_at: datetime
    tokens: int

    def to_dict(self) -> dict[str, object]:
        """Plain data for JSON."""
        return {
            "name": self.name,
            "role": self.role.value,
            "created_at": self.created_at.isoformat(),
            "tokens": self.tokens,
        }


class UnknownUserError(ConfigError):
    """No user of that name."""

    def __init__(self, name: str) -> None:
        super().__init__("users", "name", name, "no such user")


class LastAdminError(ConfigError):
    """The last admin would be removed or demoted: nobody could keep the users then."""


def clean_name(name: str) -> str:
    """A new user's name as kept: NFKC-normalised.

    Raises
    ------
    ConfigError
        With spaces around it, a control character in it, or not 1 to 80 letters,
        digits, spaces or ``._-@``.
    """
    kept = unicodedata.normalize("NFKC", name)
    if kept != kept.strip():
        raise ConfigError("users", "name", name, "no spaces around a name")
    if any(unicodedata.category(c)[0] in "CZ" and c != " " for c in kept):
        raise ConfigError("users", "name", name, "no control or separator characters in a name")
    if not kept or len(kept) > 80 or not set(kept) <= _NAME_CHARS:
        raise ConfigError("users", "name", name, "1 to 80 letters, digits, spaces or ._-@")
    return kept


def _lookup(name: str) -> str:
    """The name a sign-in or an admin's command means (NFKC, as names are kept)."""
    return unicodedata.normalize("NFKC", name)


def add_user(session: Session, name: str, role: Role, password: str) -> User:
    """A new user with this password (hashed) and role.

    Raises
    ------
    ConfigError
        A bad name, a weak password, or a name already taken.
    """
    name = clean_name(name)
    check_password(password)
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
    row = session.scalar(select(UserRow).where(UserRow.name == _lookup(name)))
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
        TokenRow(
            digest=token_digest(token), user_id=user.id, expires_at=now + timedelta(seconds=ttl_s)
        )
    )
    return token


def user_for_token(session: Session, token: str) -> User | None:
    """The user a token belongs to, with their role as it is now, while the token has
    not expired, been revoked, or lost its user (one read, no cache)."""
    found = session.execute(
        select(UserRow.id, UserRow.name, UserRow.role, TokenRow.expires_at)
        .join(TokenRow, TokenRow.user_id == UserRow.id)
        .where(TokenRow.digest == token_digest(token))
    ).first()
    if found is None or as_utc(found.expires_at) <= _now():
        return None
    return User(found.id, found.name, Role(found.role))


def revoke_token(session: Session, token: str) -> bool:
    """Sign out: the token is refused from now on; False when it was not good anyway."""
    gone = session.execute(delete(TokenRow).where(TokenRow.digest == token_digest(token)))
    return bool(getattr(gone, "rowcount", 0))


def list_users(session: Session) -> list[UserEntry]:
    """Every user, by name, with how many good tokens each has."""
    now = _now()
    tokens = (
        select(TokenRow.user_id, func.count().label("n"))
        .where(TokenRow.expires_at > now)
        .group_by(TokenRow.user_id)
        .subquery()
    )
    rows = session.execute(
        select(UserRow.name, UserRow.role, UserRow.created_at, tokens.c.n)
        .outerjoin(tokens, tokens.c.user_id == UserRow.id)
        .order_by(UserRow.name)
    )
    return [UserEntry(r.name, Role(r.role), as_utc(r.created_at), r.n or 0) for r in rows]


def remove_user(session: Session, name: str) -> None:
    """Remove a user; their tokens are refused at once (their approvals stay signed).

    Raises
    ------
    UnknownUserError
        No such user.
    LastAdminError
        The last admin.
    """
    row = _row(session, name)
    if Role(row.role) is Role.ADMIN:
        _not_last_admin(session, row, "removed")
    session.execute(delete(TokenRow).where(TokenRow.user_id == row.id))
    session.delete(row)


def set_role(session: Session, name: str, role: Role) -> User:
    """Give a user another role; their tokens carry it from their next request.

    Raises
    ------
    UnknownUserError
        No such user.
    LastAdminError
        Demoting the last admin.
    """
    row = _row(session, name)
    if Role(row.role) is Role.ADMIN and role is not Role.ADMIN:
        _not_last_admin(session, row, "demoted")
    row.role = role.value
    return User(row.id, row.name, role)


def set_password(session: Session, name: str, password: str) -> User:
    """Give a user a new password (checked as a new one's); every token of theirs is
    refused from now on (signed out everywhere).

    Raises
    ------
    UnknownUserError
        No such user.
    ConfigError
        A weak password.
    """
    row = _row(session, name)
    check_password(password)
    row.password_hash = _HASHER.hash(password)
    session.execute(delete(TokenRow).where(TokenRow.user_id == row.id))
    return User(row.id, row.name, Role(row.role))


def _row(session: Session, name: str) -> UserRow:
    row = session.scalar(select(UserRow).where(UserRow.name == _lookup(name)))
    if row is None:
        raise UnknownUserError(name)
    return row


def _not_last_admin(session: Session, row: UserRow, done: str) -> None:
    others = session.scalar(
        select(func.count())
        .select_from(UserRow)
        .where(UserRow.role == Role.ADMIN.value, UserRow.id != row.id)
    )
    if not others:
        raise LastAdminError(
            "users", "name", row.name, f"the last admin cannot be {done}: make another admin first"
        )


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


def token_digest(token: str) -> str:
    """SHA-256 of a bearer token, hex: what is kept of it (never the token itself)."""
    return hashlib.sha256(token.encode()).hexdigest()


def _now() -> datetime:
    return datetime.now(UTC)
