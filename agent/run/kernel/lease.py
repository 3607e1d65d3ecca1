"""Leases: no two runs or recoveries move the same MV or share a DCS watchdog.

A run (or a recovery) takes one lease per MV it may write and one per watchdog it may
arm, all of them, before it reads an initial value; if any is held by someone else it
refuses, naming the holder, and takes none. A lease is an exclusive ``flock`` on a file
in ``DATA_DIR/runs/.leases`` named after the server and the node, so the kernel releases
it however the holder ends (exit, crash, SIGKILL). The holder writes who it is into the
file, for the message another agent prints.

The service (several instances on one PostgreSQL) will keep the same leases in its
database; this file-based table covers every process on one data directory.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from agent.errors import LeaseError

__all__ = ["LeaseTable", "Leases", "lease_key"]


class Leases(Protocol):
    """What a run needs of a lease table: all of some leases, for a ``with`` block, or
    none (:class:`LeaseTable` on one data directory; the service's database across
    instances)."""

    def hold(self, keys: Sequence[str], holder: str) -> AbstractContextManager[None]:
        """Hold every lease of ``keys`` for the block; raise LeaseError taking none."""
        ...


def lease_key(endpoint: str, node: str) -> str:
    """The name of what a lease covers: one node of one server."""
    return f"{endpoint} {node}"


@dataclass(frozen=True)
class LeaseTable:
    """The leases of one data directory.

    Attributes
    ----------
    root
        The directory of lease files (created when missing).
    """

    root: Path

    def _path(self, key: str) -> Path:
        digest = hashlib.sha256(key.encode()).hexdigest()[:24]
        return self.root / f"{digest}.lease"

    def holder(self, key: str) -> str:
        """Who holds (or last held) ``key``, as written in its file."""
        try:
            data = json.loads(self._path(key).read_text(encoding="utf-8"))
            return f"{data['holder']} (pid {data['pid']})"
        except (OSError, ValueError, KeyError, TypeError):
            return "another agent"

    @contextmanager
    def hold(self, keys: Sequence[str], holder: str) -> Iterator[None]:
        """Hold every lease of ``keys`` for the ``with`` block, or none.

        Parameters
        ----------
        keys
            What is needed (:func:`lease_key` of each MV and watchdog node).
        holder
            Who is asking, for others' messages (a run directory, "recovery of ...").

        Raises
        ------
        LeaseError
            When any of them is held by another run or recovery (none is taken then).
        """
        self.root.mkdir(parents=True, exist_ok=True)
        held: list[int] = []
        try:
            for key in sorted(set(keys)):
                fd = os.open(self._path(key), os.O_RDWR | os.O_CREAT, 0o640)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    os.close(fd)
                    node = key.split(" ", 1)[-1]
                    raise LeaseError(
                        f"{node} is held by {self.holder(key)}: another run or recovery is "
                        "moving it; nothing was read or written"
                    ) from None
                held.append(fd)
                note = json.dumps({"holder": holder, "pid": os.getpid(), "key": key}).encode()
                os.ftruncate(fd, 0)
                os.pwrite(fd, note, 0)
            yield
        finally:
            for fd in held:
                with contextlib.suppress(OSError):
                    os.close(fd)  # closing the descriptor releases the lock
