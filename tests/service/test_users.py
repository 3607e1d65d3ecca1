"""Identity's lifecycle on both backends: names kept one way, weak passwords refused,
users listed, removed, demoted and re-passworded, and tokens that follow at once — in
the database, over HTTP for an admin, and from ``stepagent users``."""

from __future__ import annotations

import io
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from argon2 import PasswordHasher
from sqlalchemy import select, update

from agent.cli import main
from agent.errors import ConfigError
from agent.service.db import Database
from agent.service.passwords import common_passwords
from agent.service.schema import AuditRow, TokenRow, UserRow
from agent.service.users import (
    LastAdminError,
    Role,
    UnknownUserError,
    add_user,
    authenticate,
    issue_token,
    list_users,
    remove_user,
    revoke_token,
    set_password,
    set_role,
    user_for_token,
)

from ..run.harness import open_loop_plant
from .harness import service

GOOD = "a long and uncommon passphrase"


@pytest.mark.parametrize(
    ("name", "why"),
    [
        ("alice ", "no spaces around"),
        (" alice", "no spaces around"),
        ("alice\u00a0", "no spaces around"),  # NFKC makes it a plain trailing space
        ("ali\tce", "no control"),
        ("ali\x00ce", "no control"),
        ("ali\u200bce", "no control"),  # zero-width space
        ("", "1 to 80"),
        ("a" * 81, "1 to 80"),
    ],
)
def test_a_name_with_spaces_around_or_control_characters_is_refused(
    database: Database, name: str, why: str
) -> None:
    """A name with spaces around it or a control character in it is refused, naming the
    name as given, and nothing is kept."""
    with pytest.raises(ConfigError, match=why) as caught, database.session() as s:
        add_user(s, name, Role.OPERATOR, GOOD)
    assert repr(name)[:40] in str(caught.value) or len(name) > 40
    with database.session() as s:
        assert list_users(s) == []


def test_a_name_is_kept_nfkc_normalised_so_no_lookalike_sits_beside_it(
    database: Database,
) -> None:
    """Full-width ``ａｌｉｃｅ`` is kept as ``alice``: a second ``alice`` is taken, and
    either spelling signs in as the one user."""
    with database.session() as s:
        kept = add_user(s, "ａｌｉｃｅ", Role.OPERATOR, GOOD)
    assert kept.name == "alice"
    with pytest.raises(ConfigError, match="already taken"), database.session() as s:
        add_user(s, "alice", Role.VIEWER, GOOD)
    with database.session() as s:
        assert authenticate(s, "alice", GOOD) == kept
        assert authenticate(s, "ａｌｉｃｅ", GOOD) == kept


@pytest.mark.parametrize(
    ("password", "why"),
    [
        ("password", "at least 12"),
        ("12345678", "at least 12"),
        ("eleven char", "at least 12"),
        ("1qaz2wsx3edc", "most common"),
        ("QWERTY123456", "most common"),  # case does not matter
        ("Password1234!", "common password with digits or symbols around"),
        ("2024-dragon-2024", "common password with digits or symbols around"),
        ("passwordpassword", "repeats"),
        ("abcabcabcabc", "repeats"),
        ("zzzzzzzzzzzz", "repeats"),
        ("123456789012", "run of"),
        ("zyxwvutsrqpo", "run of"),
        ("qwertyuiopqw", "run of"),
    ],
)
def test_a_weak_new_password_is_refused_saying_why(
    database: Database, password: str, why: str
) -> None:
    """Short, common, a common one dressed with digits, one piece repeated, a run: each
    refused for a new user and as a new password, without the password in the message."""
    with database.session() as s:
        add_user(s, "eng", Role.ENGINEER, GOOD)
    with pytest.raises(ConfigError, match=why) as new, database.session() as s:
        add_user(s, "eng2", Role.ENGINEER, password)
    with pytest.raises(ConfigError, match=why) as changed, database.session() as s:
        set_password(s, "eng", password)
    assert repr(password) not in str(new.value) + str(changed.value)
    with database.session() as s:
        assert authenticate(s, "eng", GOOD) is not None  # unchanged


def test_the_shipped_list_holds_thousands_of_common_passwords() -> None:
    """The list ships in the package: the most common ones and long common ones in it."""
    common = common_passwords()
    assert len(common) > 5000
    assert {"password", "123456", "qwerty", "1qaz2wsx3edc", "123456654321"} <= common


def test_a_weak_password_set_before_the_rule_still_signs_in(database: Database) -> None:
    """A user kept with an 8-character password before the rule signs in as before."""
    with database.session() as s:
        s.add(
            UserRow(
                name="old",
                role="operator",
                password_hash=PasswordHasher().hash("12345678"),
                created_at=datetime.now(UTC),
            )
        )
    with database.session() as s:
        assert authenticate(s, "old", "12345678") is not None


SERVICE_COST = "$argon2id$v=19$m=65536,t=3,p=4$"  # RFC 9106's low-memory choice


@pytest.mark.real_argon2
def test_passwords_are_kept_as_argon2id_at_the_services_cost(database: Database) -> None:
    """A new user's password is stored as an argon2id hash of 3 passes over 64 MiB in 4
    lanes (the cost the tests elsewhere lower), never as the password."""
    with database.session() as s:
        add_user(s, "carol", Role.OPERATOR, GOOD)
    with database.session() as s:
        stored = s.execute(select(UserRow.password_hash)).scalar_one()
    assert stored.startswith(SERVICE_COST)
    assert GOOD not in stored


@pytest.mark.real_argon2
def test_a_hash_of_a_lower_cost_is_raised_to_the_services_at_the_next_sign_in(
    database: Database,
) -> None:
    """A password kept at a lower cost (an older release's, or these tests') still signs
    in, and is stored again at the service's cost."""
    with database.session() as s:
        s.add(
            UserRow(
                name="old",
                role="operator",
                password_hash=PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1).hash(
                    GOOD
                ),
                created_at=datetime.now(UTC),
            )
        )
    with database.session() as s:
        assert authenticate(s, "old", GOOD) is not None
    with database.session() as s:
        assert s.execute(select(UserRow.password_hash)).scalar_one().startswith(SERVICE_COST)


def test_users_are_listed_demoted_repassworded_and_removed_with_their_tokens(
    database: Database,
) -> None:
    """The list says who has which role and good tokens; a demoted user's token carries
    the new role; a new password refuses every old token and the old password; a removed
    user's token is refused and the name is free again."""
    with database.session() as s:
        admin = add_user(s, "boss", Role.ADMIN, GOOD)
        op = add_user(s, "op", Role.OPERATOR, GOOD)
        token = issue_token(s, op, ttl_s=3600.0)
        issue_token(s, admin, ttl_s=-1.0)  # expired: not counted
    with database.session() as s:
        assert [(e.name, e.role, e.tokens) for e in list_users(s)] == [
            ("boss", Role.ADMIN, 0),
            ("op", Role.OPERATOR, 1),
        ]
        set_role(s, "op", Role.VIEWER)
    with database.session() as s:
        got = user_for_token(s, token)
        assert got is not None
        assert got.role is Role.VIEWER
        set_password(s, "op", "another long passphrase")
    with database.session() as s:
        assert user_for_token(s, token) is None
        assert authenticate(s, "op", GOOD) is None
        again = authenticate(s, "op", "another long passphrase")
        assert again is not None
        token = issue_token(s, again, ttl_s=3600.0)
    with database.session() as s:
        remove_user(s, "op")
    with database.session() as s:
        assert user_for_token(s, token) is None
        assert s.scalar(select(TokenRow).where(TokenRow.user_id == op.id)) is None
        add_user(s, "op", Role.OPERATOR, GOOD)
    with pytest.raises(UnknownUserError, match="no such user"), database.session() as s:
        remove_user(s, "nobody")


def test_a_revoked_token_is_refused_and_others_stay_good(database: Database) -> None:
    """Signing out refuses that token alone; a second sign-out says it was not good."""
    with database.session() as s:
        op = add_user(s, "op", Role.OPERATOR, GOOD)
        out, kept = issue_token(s, op, ttl_s=3600.0), issue_token(s, op, ttl_s=3600.0)
    with database.session() as s:
        assert revoke_token(s, out)
    with database.session() as s:
        assert user_for_token(s, out) is None
        assert user_for_token(s, kept) == op
        assert not revoke_token(s, out)


def test_the_last_admin_is_neither_removed_nor_demoted(database: Database) -> None:
    """With one admin, removing or demoting them is refused; with two, it is done."""
    with database.session() as s:
        add_user(s, "boss", Role.ADMIN, GOOD)
    with pytest.raises(LastAdminError, match="last admin"), database.session() as s:
        remove_user(s, "boss")
    with pytest.raises(LastAdminError, match="last admin"), database.session() as s:
        set_role(s, "boss", Role.OPERATOR)
    with database.session() as s:
        add_user(s, "deputy", Role.ADMIN, GOOD)
    with database.session() as s:
        set_role(s, "boss", Role.OPERATOR)
        remove_user(s, "boss")
        assert [e.name for e in list_users(s)] == ["deputy"]


@pytest.mark.asyncio
@pytest.mark.integration
async def test_tokens_follow_sign_out_expiry_role_and_removal_at_once_over_http(
    tmp_path: Path, db_url: str
) -> None:
    """Over HTTP, with no wait between: a signed-out token is 401; an expired one is 401;
    a demoted operator's next approval is 403; a removed user's token is 401."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        http = api.http
        op = await api.user("op", Role.OPERATOR)
        assert (await http.get("/api/v1/runs", headers=op)).status_code == 200
        assert (await http.post("/api/v1/token/revoke", headers=op)).status_code == 204
        assert (await http.get("/api/v1/runs", headers=op)).status_code == 401
        assert (await http.post("/api/v1/token/revoke", headers=op)).status_code == 401

        op = await api.login("op", "op has a long password")
        assert (await http.get("/api/v1/runs", headers=op)).status_code == 200
        await api.served.service.db.run(
            lambda s: s.execute(
                update(TokenRow).values(expires_at=datetime.now(UTC) - timedelta(seconds=1))
            )
        )
        assert (await http.get("/api/v1/runs", headers=op)).status_code == 401

        op = await api.login("op", "op has a long password")
        assert (await api.approve(op)).status_code == 201
        await api.served.service.db.run(lambda s: set_role(s, "op", Role.VIEWER))
        r = await api.approve(op)
        assert r.status_code == 403
        assert "op is a viewer" in r.json()["detail"]
        await api.served.service.db.run(lambda s: remove_user(s, "op"))
        assert (await http.get("/api/v1/runs", headers=op)).status_code == 401


@pytest.mark.asyncio
@pytest.mark.integration
async def test_an_admin_keeps_the_users_over_http_and_each_change_is_audited(
    tmp_path: Path, db_url: str
) -> None:
    """An admin adds, lists, demotes, re-passwords and removes a user (each audited with
    what changed, never the password); bad input is one 4xx sentence; the last admin
    stays; a non-admin may do none of it."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        http = api.http
        boss = await api.user("boss", Role.ADMIN)
        eng = await api.user("eng", Role.ENGINEER)
        new = {"name": "carol", "role": "operator", "password": GOOD}
        assert (await http.post("/api/v1/users", json=new, headers=eng)).status_code == 403
        assert (await http.get("/api/v1/users", headers=eng)).status_code == 403
        r = await http.post("/api/v1/users", json=new, headers=boss)
        assert r.status_code == 201, r.text
        assert r.json() == {"name": "carol", "role": "operator"}
        r = await http.post("/api/v1/users", json={**new, "name": "carol "}, headers=boss)
        assert r.status_code == 422
        assert r.json()["detail"] == "users: name = 'carol ': no spaces around a name"
        r = await http.post("/api/v1/users", json={**new, "password": "password"}, headers=boss)
        assert r.status_code == 422
        assert "at least 12 characters" in r.json()["detail"]
        listed = (await http.get("/api/v1/users", headers=boss)).json()
        assert [(u["name"], u["role"]) for u in listed] == [
            ("admin", "admin"),
            ("boss", "admin"),
            ("carol", "operator"),
            ("eng", "engineer"),
        ]

        carol = await api.login("carol", GOOD)
        r = await http.put("/api/v1/users/carol/role", json={"role": "viewer"}, headers=boss)
        assert r.json() == {"name": "carol", "role": "viewer"}
        assert (await api.approve(carol)).status_code == 403
        r = await http.put(
            "/api/v1/users/carol/password", json={"password": "a new long passphrase"}, headers=boss
        )
        assert r.status_code == 204
        assert (await http.get("/api/v1/runs", headers=carol)).status_code == 401
        carol = await api.login("carol", "a new long passphrase")
        assert (await http.delete("/api/v1/users/carol", headers=boss)).status_code == 204
        assert (await http.get("/api/v1/runs", headers=carol)).status_code == 401
        r = await http.delete("/api/v1/users/carol", headers=boss)
        assert r.status_code == 404
        assert r.json()["detail"] == "no user 'carol'"

        await http.delete("/api/v1/users/admin", headers=boss)
        r = await http.delete("/api/v1/users/boss", headers=boss)
        assert r.status_code == 409
        assert "the last admin cannot be removed" in r.json()["detail"]

        await api.served.service.audit.flush()
        rows = await api.served.service.db.run(
            lambda s: [
                (a.user, a.action, a.status, a.detail)
                for a in s.scalars(
                    select(AuditRow).where(AuditRow.action.like("% /api/v1/users%"))
                ).all()
            ]
        )
        assert ("boss", "POST /api/v1/users", 201, "added 'carol' as operator") in rows
        assert ("boss", "PUT /api/v1/users/carol/role", 200, "'carol' is now viewer") in rows
        assert ("boss", "DELETE /api/v1/users/carol", 204, "removed 'carol'") in rows
        (last,) = [r for r in rows if r[:3] == ("boss", "DELETE /api/v1/users/boss", 409)]
        assert "the last admin cannot be removed" in last[3]  # a refusal says why (it was "")
        assert not any(GOOD in r[3] or "a new long" in r[3] for r in rows)


def test_the_users_command_lists_removes_demotes_and_repasswords(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``stepagent users add|list|set-role|set-password|remove`` each do what they say,
    audited; a weak password or an unknown user is one line and exit 2."""
    monkeypatch.setenv("STEPAGENT_DATA_DIR", str(tmp_path))
    monkeypatch.delenv("STEPAGENT_DATABASE_URL", raising=False)

    def users(*args: str, stdin: str = "") -> int:
        monkeypatch.setattr("sys.stdin", io.StringIO(stdin))
        return main(["users", *args])

    assert users("add", "boss", "--role", "admin", stdin=GOOD + "\n") == 0
    assert users("add", "op", "--role", "operator", stdin=GOOD + "\n") == 0
    assert users("add", "weak", "--role", "viewer", stdin="password1234\n") == 2
    assert "common password" in capsys.readouterr().err
    assert users("set-role", "op", "viewer") == 0
    assert users("set-password", "op", stdin="another long passphrase\n") == 0
    assert users("list") == 0
    out = capsys.readouterr().out
    assert "user 'op' is now viewer" in out
    assert [line.split()[:2] for line in out.splitlines()[-2:]] == [
        ["boss", "admin"],
        ["op", "viewer"],
    ]
    assert users("remove", "nobody") == 2
    assert "no such user" in capsys.readouterr().err
    assert users("remove", "boss") == 2
    assert "last admin" in capsys.readouterr().err
    assert users("remove", "op") == 0
    db = Database(f"sqlite:///{tmp_path / 'service' / 'stepagent.db'}")
    try:
        with db.session() as s:
            assert authenticate(s, "op", "another long passphrase") is None
            actions = [a.action for a in s.scalars(select(AuditRow).order_by(AuditRow.id))]
    finally:
        db.close()
    assert actions == [
        "users add",
        "users add",
        "users set-role",
        "users set-password",
        "users remove",
    ]
