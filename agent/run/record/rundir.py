"""One run = one directory: the audit record of a test, and what ``stepagent fit`` reads.

``runs/<UTC start>-<plan slug>/`` under the data directory holds ``plan.json`` (the
approved plan, validated content), ``approval.json`` (and ``spend.json``, the run's
signed use of a service approval), ``precheck.json`` (the gate's
report), ``tags.json`` (ranges and units of the recorded tags), ``conditions.json`` (the
tuning of the loops kept in AUTO, at the start and the end), ``schedule.json`` (the
designed moves), ``journal.jsonl``, ``data.csv``, and at the end ``models.json``,
``step_responses.csv``, ``report.png`` and ``summary.txt``.

While an agent runs (or recovers) a test it holds an exclusive lock on the directory's
``LOCK`` file; the kernel drops it when the process dies, however it dies. A run whose
lock is held is alive and is never "recovered" by another agent.

Every file is made to survive power loss: the directory is fsynced when created, and the
JSON files are written atomically (write, fsync, rename, fsync the directory). A
directory that cannot be understood — no readable plan, no genuine approval, a journal
naming states this agent does not know — is *set aside*: a ``SET_ASIDE`` file says why,
and no later scan takes it up again (:meth:`RunDir.scan`). It never stops another run.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from agent.errors import DataFileError, LeaseError, RecordError, StepAgentError
from agent.logs import get_logger
from agent.plan import Plan, parse_plan
from agent.run.record.durable import fsync_dir, write_atomic
from agent.run.record.events import StateEvent
from agent.run.record.journal import Journal
from agent.run.record.runstate import FINAL, RunState

__all__ = ["RunDir", "RunScan", "write_json_file"]

_log = get_logger(__name__)


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-") or "run"


def write_json_file(target: Path, data: Any) -> Path:
    """Write ``data`` as indented JSON to ``target`` atomically: a crash leaves the old
    file or the new.

    Raises
    ------
    RecordError
        When it cannot be written (disk full, I/O error).
    """
    text = json.dumps(data, indent=2, default=str, allow_nan=False)
    try:
        write_atomic(target, text.encode("utf-8"))
    except OSError as exc:
        raise RecordError(f"{target}: cannot be written ({exc.strerror or exc})") from None
    return target


@dataclass(frozen=True)
class RunDir:
    """Paths of one run directory.

    Attributes
    ----------
    path
        The directory.
    """

    path: Path

    @classmethod
    def create(cls, runs: Path, plan: Plan, started: datetime) -> RunDir:
        """A new, empty run directory for ``plan`` under ``runs``, with the plan in it."""
        stem = f"{started.strftime('%Y%m%dT%H%M%SZ')}-{_slug(plan.name)}"
        path = runs / stem
        n = 1
        while path.exists():
            n += 1
            path = runs / f"{stem}-{n}"
        path.mkdir(parents=True)
        fsync_dir(path.parent)
        rd = cls(path)
        rd.write_json("plan.json", plan.model_dump(mode="json"))
        return rd

    @property
    def journal(self) -> Path:
        """``journal.jsonl``."""
        return self.path / "journal.jsonl"

    @property
    def data(self) -> Path:
        """``data.csv``."""
        return self.path / "data.csv"

    @property
    def stop_file(self) -> Path:
        """Create this file (``STOP``) to abort the run."""
        return self.path / "STOP"

    def plan(self) -> Plan:
        """The plan the run was approved with.

        Raises
        ------
        DataFileError
            When the directory holds no valid plan.
        """
        return parse_plan(self.read_json("plan.json"), str(self.path / "plan.json"))

    @property
    def set_aside_file(self) -> Path:
        """``SET_ASIDE``: why no agent takes this directory up (see :meth:`set_aside`)."""
        return self.path / "SET_ASIDE"

    def write_json(self, name: str, data: Any) -> Path:
        """Write ``name`` (indented JSON) atomically: a crash leaves the old file or the new.

        Raises
        ------
        RecordError
            When it cannot be written (disk full, I/O error).
        """
        return write_json_file(self.path / name, data)

    def set_aside(self, why: str) -> None:
        """Mark the directory as one no agent may take up again, saying why (logged)."""
        _log.error("run directory set aside", run=str(self.path), reason=why)
        try:
            write_atomic(self.set_aside_file, (why + "\n").encode("utf-8"))
        except OSError as exc:
            _log.error("SET_ASIDE not written", run=str(self.path), reason=str(exc))

    def read_json(self, name: str) -> Any:
        """Read ``name``.

        Raises
        ------
        DataFileError
            When it is missing or not JSON.
        """
        p = self.path / name
        try:
            return json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise DataFileError(str(p), "", None, "missing: is this a run directory?") from None
        except json.JSONDecodeError as exc:
            raise DataFileError(str(p), "", None, f"not JSON ({exc.msg})") from None

    @contextmanager
    def hold(self) -> Iterator[None]:
        """Hold the run's lock for the ``with`` block.

        Raises
        ------
        LeaseError
            When another process holds it (that agent is running this test).
        """
        fd = os.open(self.path / "LOCK", os.O_RDWR | os.O_CREAT, 0o640)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise LeaseError(
                    f"{self.path}: another agent is running this test (its lock is held)"
                ) from None
            yield
        finally:
            os.close(fd)  # closing the descriptor releases the lock

    def alive(self) -> bool:
        """Another process holds the run's lock."""
        try:
            with self.hold():
                return False
        except LeaseError:
            return True

    def state(self) -> RunState | None:
        """The last state in the journal (``None`` when it names none)."""
        states = [e.state for e in Journal.read(self.journal) if isinstance(e, StateEvent)]
        return states[-1] if states else None

    def finished(self) -> bool:
        """The journal ends in a final state (DONE, ABORTED, FAILED)."""
        return self.state() in FINAL

    @staticmethod
    def scan(runs: Path) -> RunScan:
        """The run directories under ``runs`` an agent must look at: those not finished and
        not alive (no process holds the lock), and those that cannot be read at all.

        Never raises for what a directory holds: one bad directory is reported, not a
        reason to stop looking at the others.
        """
        if not runs.is_dir():
            return RunScan((), ())
        unfinished: list[RunDir] = []
        unreadable: list[tuple[RunDir, str]] = []
        for p in sorted(runs.iterdir()):
            rd = RunDir(p)
            if p.name.startswith(".") or not p.is_dir() or rd.set_aside_file.exists():
                continue
            if not rd.journal.exists():
                continue  # never started a journal: nothing was ever written from it
            try:
                if not rd.finished() and not rd.alive():
                    unfinished.append(rd)
            except (OSError, StepAgentError) as exc:
                unreadable.append((rd, str(exc)))
        return RunScan(tuple(unfinished), tuple(unreadable))

    @staticmethod
    def unfinished(runs: Path) -> list[RunDir]:
        """Run directories under ``runs`` whose journal does not end in a final state and
        whose agent is gone (no process holds the lock)."""
        return list(RunDir.scan(runs).unfinished)


@dataclass(frozen=True)
class RunScan:
    """What :meth:`RunDir.scan` found.

    Attributes
    ----------
    unfinished
        Runs whose journal does not end in a final state, their agent gone.
    unreadable
        ``(run, why)`` of directories that could not be read.
    """

    unfinished: tuple[RunDir, ...]
    unreadable: tuple[tuple[RunDir, str], ...]
