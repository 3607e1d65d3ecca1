"""The service's database: an engine for the configured URL, sessions, and the
migrations applied on start.

The default is an SQLite file in ``DATA_DIR/service`` (write-ahead log, so readers never
wait on the writer), readable by the service's own account alone: the folder 0700, the
file and its ``-wal``/``-shm`` 0600 (they hold password hashes, approvals, the audit
log); several instances (units, sites) share one PostgreSQL
(``postgresql+psycopg://...``). SQLAlchemy's calls block: the service makes them from a
worker thread (:meth:`Database.run`), so no scan of a running test waits on the disk.
Those are :data:`DB_THREADS` threads of the database's own, never the event loop's
default pool: a run's secure connect and reconnect (its way back's too) check their
certificates there, and a slow database with a flood of requests (each reads its token's
user, good or made up) held every thread of it.

STOP's reads have a lane of their own (:meth:`Database.run_reserved`): their own worker
thread and their own connection, so a STOP waits neither behind the worker threads every
other request shares nor behind a pool they hold, and for a bounded time only.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

from agent.errors import SettingsError
from agent.logs import get_logger
from agent.service.workers import Workers

__all__ = ["DB_THREADS", "Database", "default_url", "private_dir"]

_log = get_logger(__name__)
_MIGRATIONS = Path(__file__).resolve().parent / "migrations"
DB_THREADS = 8  # worker threads of Database.run (the engine's pool holds 5, 10 more on demand)
T = TypeVar("T")


def private_dir(folder: Path) -> Path:
    """``folder``, made if missing, for the service's own account alone (0700, also when
    it was there before with wider rights)."""
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    return folder


def default_url(data_dir: Path) -> str:
    """The embedded default: an SQLite file in ``data_dir/service`` (0700)."""
    folder = private_dir(data_dir / "service")
    return f"sqlite:///{(folder / 'stepagent.db').resolve()}"


def _private_sqlite(path: Path) -> None:
    """The database file 0600 before SQLite opens it (SQLite gives its ``-wal`` and
    ``-shm`` the file's own mode), and those of an older start narrowed too."""
    os.close(os.open(path, os.O_RDWR | os.O_CREAT, 0o600))
    for name in (path, *(path.with_name(path.name + s) for s in ("-wal", "-shm", "-journal"))):
        if name.exists():
            os.chmod(name, 0o600)


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA busy_timeout=10000")
    cursor.close()


class Database:
    """One database, for one service process.

    Parameters
    ----------
    url
        SQLAlchemy URL (``sqlite:///...`` or ``postgresql+psycopg://...``).

    Raises
    ------
    SettingsError
        When the URL cannot be used.
    """

    def __init__(self, url: str) -> None:
        try:
            parsed = make_url(url)
        except ArgumentError:
            raise SettingsError(
                "environment", "STEPAGENT_DATABASE_URL", "(hidden)", "not a database URL"
            ) from None
        self.url = url
        self.backend = parsed.get_backend_name()
        self.shown = parsed.render_as_string(hide_password=True)
        kwargs: dict[str, Any] = {"pool_pre_ping": True}
        if self.backend == "sqlite":
            kwargs["connect_args"] = {"check_same_thread": False, "timeout": 10}
            if parsed.database and parsed.database != ":memory:":
                _private_sqlite(Path(parsed.database))
        self.engine: Engine = create_engine(url, **kwargs)
        # STOP's lane: one connection (and one spare) no other request can hold (an
        # in-memory SQLite is one database per connection: it shares the engine).
        self._reserved_engine: Engine = (
            self.engine
            if self.backend == "sqlite" and parsed.database in (None, "", ":memory:")
            else create_engine(url, pool_size=1, max_overflow=1, pool_timeout=5, **kwargs)
        )
        if self.backend == "sqlite":
            event.listen(self.engine, "connect", _sqlite_pragmas)
            if self._reserved_engine is not self.engine:
                event.listen(self._reserved_engine, "connect", _sqlite_pragmas)
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)
        self._reserved_sessions = sessionmaker(self._reserved_engine, expire_on_commit=False)
        self._reserved = Workers(2, "stop-lane")
        self._workers = Workers(DB_THREADS, "db")

    def migrate(self) -> None:
        """Bring the schema to the newest migration (on every start).

        Raises
        ------
        SettingsError
            When the database cannot be reached.
        """
        config = Config()
        config.set_main_option("script_location", str(_MIGRATIONS))
        try:
            with self.engine.begin() as connection:
                config.attributes["connection"] = connection
                command.upgrade(config, "head")
        except OperationalError as exc:
            raise SettingsError(
                "environment",
                "STEPAGENT_DATABASE_URL",
                self.shown,
                f"cannot reach the database ({str(exc.orig).strip().splitlines()[0]})",
            ) from None
        with self._reserved_sessions.begin() as session:  # STOP's connection, open now
            session.execute(text("SELECT 1"))
        _log.info("database ready", url=self.shown)

    @contextmanager
    def session(self) -> Iterator[Session]:
        """A session in one transaction: committed at the end of the block, rolled back
        on an exception."""
        with self._sessions.begin() as session:
            yield session

    async def run(self, work: Callable[[Session], T]) -> T:
        """``work(session)`` in one transaction, in one of the database's worker threads
        (not the event loop's default pool)."""

        def call() -> T:
            with self.session() as session:
                return work(session)

        return await asyncio.wrap_future(self._workers.submit(call))

    async def run_reserved(self, work: Callable[[Session], T], timeout_s: float) -> T:
        """``work(session)`` in one transaction on STOP's lane: its own worker threads and
        connection, for at most ``timeout_s``.

        Parameters
        ----------
        work
            A short read (a token's user).
        timeout_s
            How long to wait for it, s.

        Raises
        ------
        TimeoutError
            When the database has not answered in ``timeout_s`` (the read is left to
            finish in its thread; the caller does not wait for it).
        """

        def call() -> T:
            with self._reserved_sessions.begin() as session:
                return work(session)

        return await asyncio.wait_for(asyncio.wrap_future(self._reserved.submit(call)), timeout_s)

    def ping(self) -> bool:
        """The database answers."""
        try:
            with self.engine.connect() as connection:
                connection.execute(text("SELECT 1"))
        except OperationalError:
            return False
        return True

    def close(self) -> None:
        """Close every pooled connection; STOP's lane lets a read it gave up on finish
        in its thread, unwaited."""
        self._reserved.shutdown()
        self._workers.shutdown()
        self.engine.dispose()
        self._reserved_engine.dispose()
