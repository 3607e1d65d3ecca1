"""The database layer on both backends: migrations that agree with the schema, users
and tokens, and leases that no two runs — of one instance or of two — share."""

from __future__ import annotations

import asyncio
import stat
from pathlib import Path

import pytest
from alembic import command
from alembic.config import Config
from sqlalchemy import inspect

from agent.errors import ConfigError, LeaseError, ServiceStoppingError
from agent.run.kernel.lease import LeaseTable, lease_key
from agent.service.db import Database
from agent.service.leases import BothLeases, DbLeases
from agent.service.schema import Base
from agent.service.users import (
    Role,
    add_user,
    authenticate,
    ensure_admin,
    issue_token,
    user_for_token,
)

MIGRATIONS = Path(__file__).resolve().parents[2] / "agent" / "service" / "migrations"
KEY = lease_key("opc.tcp://127.0.0.1:4840/stepagent/sim", "TIC-101.OP")


def test_the_migrations_make_exactly_the_schema(database: Database) -> None:
    """After the migrations every table of the schema exists, and Alembic finds nothing
    the schema has that the migrations lack."""
    tables = set(inspect(database.engine).get_table_names())
    assert set(Base.metadata.tables) <= tables
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    with database.engine.begin() as connection:
        config.attributes["connection"] = connection
        command.check(config)  # raises when autogenerate would change anything


def test_migrating_twice_changes_nothing(database: Database) -> None:
    """The service migrates on every start: the second time is a no-op."""
    database.migrate()
    assert database.ping()


def test_a_user_logs_in_with_a_token_that_expires(database: Database) -> None:
    """The right password gives the user, a token finds them until it expires; a wrong
    password or an unknown name gives nobody."""
    with database.session() as s:
        add_user(s, "op1", Role.OPERATOR, "correct horse")
    with database.session() as s:
        user = authenticate(s, "op1", "correct horse")
        assert user is not None
        assert user.role is Role.OPERATOR
        assert authenticate(s, "op1", "wrong horse") is None
        assert authenticate(s, "nobody", "correct horse") is None
        token = issue_token(s, user, ttl_s=3600.0)
        gone = issue_token(s, user, ttl_s=-1.0)
    with database.session() as s:
        assert user_for_token(s, token) == user
        assert user_for_token(s, gone) is None
        assert user_for_token(s, "not a token") is None


def test_bad_users_are_refused_in_one_message(database: Database) -> None:
    """A short password, a taken name: one ConfigError naming the field."""
    with database.session() as s:
        add_user(s, "eng", Role.ENGINEER, "long enough, surely")
    with pytest.raises(ConfigError, match="password"), database.session() as s:
        add_user(s, "eng2", Role.ENGINEER, "short")
    with pytest.raises(ConfigError, match="already taken"), database.session() as s:
        add_user(s, "eng", Role.ENGINEER, "long enough, surely")


def test_the_first_start_makes_an_admin_whose_password_only_the_owner_reads(
    database: Database, tmp_path: Path
) -> None:
    """No users: an admin is made, its password in a 0600 file that logs in; a second
    start with users makes none."""
    with database.session() as s:
        path = ensure_admin(s, tmp_path / "service")
    assert path is not None
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    with database.session() as s:
        assert authenticate(s, "admin", path.read_text().strip()) is not None
        assert ensure_admin(s, tmp_path / "service") is None


def test_a_lease_is_held_by_one_instance_at_a_time(database: Database) -> None:
    """Instance A holds the MV: instance B's run is refused (naming A) and takes none of
    its other leases either; once A is done, B gets them."""
    a, b = DbLeases(database, "unit-a"), DbLeases(database, "unit-b")
    other = lease_key("opc.tcp://127.0.0.1:4840/stepagent/sim", "WATCHDOG.COUNT")
    with a.hold([KEY], "a run of 'TIC-101 open loop'"):
        with pytest.raises(LeaseError, match="on instance 'unit-a'"), b.hold([other, KEY], "b"):
            pass
        assert [k for k, _, _ in a.held()] == [KEY]  # b took nothing
    with b.hold([other, KEY], "b"):
        assert {k for k, _, _ in b.held()} == {KEY, other}
    assert a.held() == []


def test_an_instance_clears_only_its_own_leases_at_start(database: Database) -> None:
    """A crashed instance's leases stay for everyone else; only it, starting again,
    drops them (its recovery then takes them anew)."""
    a, b = DbLeases(database, "unit-a"), DbLeases(database, "unit-b")
    with database.session() as s:
        from datetime import UTC, datetime

        from agent.service.schema import LeaseRow

        s.add(
            LeaseRow(key=KEY, holder="a dead run", instance="unit-a", acquired_at=datetime.now(UTC))
        )
    assert b.clear_own() == 0
    with pytest.raises(LeaseError), b.hold([KEY], "b"):
        pass
    assert a.clear_own() == 1
    with b.hold([KEY], "b"):
        pass


def test_database_and_file_leases_are_held_together(database: Database, tmp_path: Path) -> None:
    """A run of the service holds the data directory's file lease too: a CLI run on the
    same machine is refused while it runs."""
    files = LeaseTable(tmp_path / "leases")
    both = BothLeases(DbLeases(database, "unit-a"), files)
    with both.hold([KEY], "service run"), pytest.raises(LeaseError), files.hold([KEY], "CLI"):
        pass
    with files.hold([KEY], "a CLI run"):
        pass


@pytest.mark.asyncio
async def test_a_read_after_the_database_closed_is_refused_at_once(database: Database) -> None:
    """A read sent after the database closed (a schedule's fire finishing after the
    service stopped) is refused at once: its threads are gone, and it waited forever."""
    database.close()
    with pytest.raises(ServiceStoppingError, match="the db threads are closed"):
        await asyncio.wait_for(database.run(lambda s: 1), 5)
