"""The service's tests run against both database backends: the embedded SQLite file and
the PostgreSQL server on 127.0.0.1:5432 (database ``test``, trust auth), each test in a
schema of its own. Without that server the PostgreSQL cases are skipped, saying so — or,
with ``STEPAGENT_REQUIRE_POSTGRES=1`` (CI), they fail."""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.exc import OperationalError

from agent.service.db import Database, default_url

PG_SERVER = "postgresql+psycopg://postgres@127.0.0.1:5432/test"


def _postgres_reachable() -> str | None:
    """Why PostgreSQL cannot be used, or ``None``."""
    try:
        engine = create_engine(PG_SERVER, connect_args={"connect_timeout": 3})
        with engine.connect() as connection:
            connection.execute(text("SELECT 1"))
        engine.dispose()
    except OperationalError as exc:
        return str(exc.orig).strip().splitlines()[0]
    return None


PG_PROBLEM = _postgres_reachable()


def postgres_schema_url() -> Iterator[str]:
    """A URL whose connections use a fresh schema of their own (dropped afterwards)."""
    if PG_PROBLEM is not None:
        if os.environ.get("STEPAGENT_REQUIRE_POSTGRES") == "1":
            pytest.fail(f"PostgreSQL required but not reachable at 127.0.0.1:5432: {PG_PROBLEM}")
        pytest.skip(f"PostgreSQL not reachable at 127.0.0.1:5432 ({PG_PROBLEM}): skipped")
    schema = f"t_{secrets.token_hex(6)}"
    admin = create_engine(PG_SERVER)
    with admin.begin() as connection:
        connection.execute(text(f"CREATE SCHEMA {schema}"))
    try:
        yield f"{PG_SERVER}?options=-csearch_path%3D{schema}"
    finally:
        with admin.begin() as connection:
            connection.execute(text(f"DROP SCHEMA {schema} CASCADE"))
        admin.dispose()


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A database URL for each backend."""
    if request.param == "sqlite":
        yield default_url(tmp_path)
    else:
        yield from postgres_schema_url()


@pytest.fixture
def database(db_url: str) -> Iterator[Database]:
    """A migrated database on each backend."""
    db = Database(db_url)
    db.migrate()
    try:
        yield db
    finally:
        db.close()
