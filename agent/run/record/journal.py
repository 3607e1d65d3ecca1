"""The run's journal: every write recorded, and fsynced, before it is sent.

One JSON object per line in ``journal.jsonl`` of the run directory, each one of the
events of :mod:`agent.run.record.events`. A run that dies is found from it at the next start
(the MVs' values before the test, the last value the agent set, a write in flight).
Appending is the only operation; nothing already written is rewritten.

It survives power loss: the file and its directory are fsynced when it is created, each
record is fsynced before :meth:`Journal.append` returns, and a journal whose last line
was cut (the agent died mid-write) gets that line closed and marked (a ``torn_tail``
event holding the cut bytes) before anything is appended after it. The reader skips a
line it cannot understand — torn, binary, an unknown event or state — with a warning,
and reads on: one bad line never hides the rest.

Every failure to write becomes :class:`~agent.errors.RecordError`, so the caller decides
what a full disk means (end the test; during the return, report it and go on).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from agent.errors import RecordError
from agent.logs import get_logger
from agent.run.record.durable import fsync_dir
from agent.run.record.events import Event, TornTailEvent, UnreadableRecordError, parse_event

__all__ = ["Journal", "JournalRead", "UnwritableJournal"]

_log = get_logger(__name__)
_TORN_KEEP = 4096  # bytes of a torn line kept in its torn_tail event


@dataclass(frozen=True)
class JournalRead:
    """What a journal file holds.

    Attributes
    ----------
    events
        The events, in order.
    warnings
        One line per record skipped (line number and why).
    """

    events: tuple[Event, ...]
    warnings: tuple[str, ...]


class Journal:
    """An append-only, fsynced JSON-lines file of events.

    Parameters
    ----------
    path
        The journal file (created, with its directory, when missing; a torn last line is
        closed and marked before the first append).

    Raises
    ------
    RecordError
        When the file cannot be opened, created or repaired.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            new = not path.exists()
            path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o640)
            if new:
                os.fsync(self._fd)
                fsync_dir(path.parent)
            else:
                self._close_torn_tail()
        except OSError as exc:
            raise RecordError(
                f"{path}: the journal cannot be opened ({exc.strerror or exc})"
            ) from None

    def _close_torn_tail(self) -> None:
        size = os.fstat(self._fd).st_size
        if size == 0:
            return
        tail = os.pread(self._fd, min(size, 1 << 16), max(0, size - (1 << 16)))
        if tail.endswith(b"\n"):
            return
        cut = tail.rsplit(b"\n", 1)[-1]
        os.write(self._fd, b"\n")
        text = cut[-_TORN_KEEP:].decode("utf-8", errors="replace")
        _log.warning("journal's last line was cut; closed and marked", journal=str(self.path))
        self.append(TornTailEvent(text, datetime.now(UTC)))

    def append(self, event: Event) -> None:
        """Write one event and fsync it before returning.

        Raises
        ------
        RecordError
            When it cannot be written (disk full, I/O error, closed).
        """
        line = (json.dumps(event.to_record(), sort_keys=True, allow_nan=False) + "\n").encode()
        try:
            written = os.write(self._fd, line)
            if written != len(line):
                raise OSError(28, f"short write ({written} of {len(line)} bytes)")
            os.fsync(self._fd)
        except OSError as exc:
            raise RecordError(
                f"{self.path}: the journal cannot be written ({exc.strerror or exc})"
            ) from None

    def close(self) -> None:
        """Close the file (records already written stay on disk)."""
        try:
            os.close(self._fd)
        except OSError as exc:
            _log.warning("journal did not close cleanly", journal=str(self.path), reason=str(exc))

    @staticmethod
    def load(path: Path) -> JournalRead:
        """Every event of a journal, skipping (with a warning) what cannot be read.

        A missing file is an empty journal. Reading never raises for the content.

        Raises
        ------
        RecordError
            When the file exists but cannot be read at all (permissions, I/O error).
        """
        if not path.is_file():
            return JournalRead((), ())
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise RecordError(
                f"{path}: the journal cannot be read ({exc.strerror or exc})"
            ) from None
        events: list[Event] = []
        warnings: list[str] = []
        lines = raw.split(b"\n")
        for number, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                events.append(parse_event(json.loads(line.decode("utf-8"))))
            except (UnicodeDecodeError, json.JSONDecodeError, UnreadableRecordError) as exc:
                torn = number == len(lines)  # no newline after it: cut mid-write
                why = "cut mid-write" if torn else str(exc)
                warnings.append(f"{path}:{number}: skipped ({why})")
        for w in warnings:
            _log.warning("journal record skipped", detail=w)
        return JournalRead(tuple(events), tuple(warnings))

    @staticmethod
    def read(path: Path) -> list[Event]:
        """The events of a journal (see :meth:`load`), without the warnings."""
        return list(Journal.load(path).events)


class UnwritableJournal(Journal):
    """A journal that cannot be opened (a full or read-only disk): every append fails
    with :class:`RecordError`, so the best-effort writers of the way back go on without it.

    Parameters
    ----------
    path
        The journal that could not be opened.
    reason
        Why, for every refused append.
    """

    def __init__(self, path: Path, reason: str) -> None:
        self.path = path
        self._reason = reason

    def append(self, event: Event) -> None:
        """Refuse, always.

        Raises
        ------
        RecordError
            With the reason the journal could not be opened.
        """
        raise RecordError(self._reason)

    def close(self) -> None:
        """Nothing to close."""
