"""Leases in the database: no two runs or recoveries — of this process or of another
service instance sharing the database — move the same MV or share a DCS watchdog.

A run takes all its leases in one transaction (an insert per key; the key is the
primary key, so a taken one fails the whole insert) or none, and gives them back when
it ends. The file leases of the data directory are held as well (:class:`BothLeases`),
so a CLI ``stepagent run`` on the same machine is refused too. A lease outlives a
crashed process: only the same instance, starting again, clears its own before it
recovers its runs (another instance never takes a lease it does not hold).

A run whose return could not finish (RETURN_PENDING) keeps its database leases
(:meth:`DbLeases.keep`): its MVs may still be where the test left them, and another
instance, which cannot see this one's run directories, must not take them for values
before a test of its own. They go when the run is recovered.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from datetime import UTC, datetime

from sqlalchemy import delete, select, update
from sqlalchemy.exc import IntegrityError

from agent.errors import LeaseError
from agent.run.kernel.lease import Leases
from agent.service.db import Database
from agent.service.schema import LeaseRow

__all__ = ["BothLeases", "DbLeases"]


class DbLeases:
    """The lease table of the database, for one instance.

    Parameters
    ----------
    db
        The database.
    instance
        This service instance's name.
    """

    def __init__(self, db: Database, instance: str) -> None:
        self._db = db
        self._instance = instance

    @contextmanager
    def hold(self, keys: Sequence[str], holder: str) -> Iterator[None]:
        """Hold every lease of ``keys`` for the block, or none.

        Raises
        ------
        LeaseError
            Naming the node and who holds it (which instance), when one is taken.
        """
        wanted = self.take(keys, holder)
        try:
            yield
        finally:
            self.release(wanted, holder)

    def take(self, keys: Sequence[str], holder: str) -> list[str]:
        """Take every lease of ``keys`` for ``holder`` until :meth:`release`, or none.

        Returns
        -------
        list of str
            The keys taken, sorted.

        Raises
        ------
        LeaseError
            Naming the node and who holds it (which instance), when one is taken.
        """
        wanted = sorted(set(keys))
        try:
            with self._db.session() as session:
                now = datetime.now(UTC)
                for key in wanted:
                    session.add(
                        LeaseRow(key=key, holder=holder, instance=self._instance, acquired_at=now)
                    )
                session.flush()
        except IntegrityError:
            raise self._taken(wanted) from None
        return wanted

    def _taken(self, keys: list[str]) -> LeaseError:
        with self._db.session() as session:
            rows = session.scalars(select(LeaseRow).where(LeaseRow.key.in_(keys))).all()
        if not rows:
            return LeaseError("a lease was taken meanwhile by another run: try again")
        row = rows[0]
        node = row.key.split(" ", 1)[-1]
        return LeaseError(
            f"{node} is held by {row.holder} on instance {row.instance!r}: another run or "
            "recovery is moving it; nothing was read or written"
        )

    def release(self, keys: Sequence[str], holder: str) -> None:
        """Give back this holder's leases of ``keys``."""
        with self._db.session() as session:
            session.execute(
                delete(LeaseRow).where(
                    LeaseRow.key.in_(list(keys)),
                    LeaseRow.holder == holder,
                    LeaseRow.instance == self._instance,
                )
            )

    def keep(self, keys: Sequence[str], holder: str, kept_as: str) -> None:
        """Keep this holder's leases of ``keys`` past the end of its ``hold`` block, held
        from now on by ``kept_as`` (in one update: no instant without them), until
        :meth:`release` of ``kept_as`` or this instance's next start."""
        with self._db.session() as session:
            session.execute(
                update(LeaseRow)
                .where(
                    LeaseRow.key.in_(list(keys)),
                    LeaseRow.holder == holder,
                    LeaseRow.instance == self._instance,
                )
                .values(holder=kept_as)
            )

    def clear_own(self) -> int:
        """At this instance's start: drop the leases its previous process left (that
        process is gone; recovery then takes them again). Returns how many."""
        with self._db.session() as session:
            result = session.execute(delete(LeaseRow).where(LeaseRow.instance == self._instance))
        return int(getattr(result, "rowcount", 0) or 0)

    def held(self) -> list[tuple[str, str, str]]:
        """``(key, holder, instance)`` of every lease held now."""
        with self._db.session() as session:
            rows = session.scalars(select(LeaseRow).order_by(LeaseRow.key)).all()
        return [(r.key, r.holder, r.instance) for r in rows]


class BothLeases:
    """The database's leases and the data directory's file leases, both or neither."""

    def __init__(self, *tables: Leases) -> None:
        self._tables = tables

    @contextmanager
    def hold(self, keys: Sequence[str], holder: str) -> Iterator[None]:
        """Hold ``keys`` in every table for the block.

        Raises
        ------
        LeaseError
            When any table refuses (none is then held).
        """
        with ExitStack() as stack:
            for table in self._tables:
                stack.enter_context(table.hold(keys, holder))
            yield
