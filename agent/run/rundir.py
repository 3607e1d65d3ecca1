"""One run = one directory: the audit record of a test, and what ``stepagent fit`` reads.

``runs/<UTC start>-<plan slug>/`` under the data directory holds ``plan.json`` (the
approved plan, validated content), ``approval.json``, ``precheck.json`` (the gate's
report), ``tags.json`` (ranges and units of the recorded tags), ``schedule.json`` (the
designed moves), ``journal.jsonl``, ``data.csv``, and at the end ``models.json``,
``step_responses.csv``, ``report.png`` and ``summary.txt``.

While an agent runs (or recovers) a test it holds an exclusive lock on the directory's
``LOCK`` file; the kernel drops it when the process dies, however it dies. A run whose
lock is held is alive and is never "recovered" by another agent.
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

from agent.errors import DataFileError, StepAgentError
from agent.plan import Plan, parse_plan
from agent.run.journal import Journal
from agent.run.state import FINAL, RunState

__all__ = ["RunDir"]


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-") or "run"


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

    def write_json(self, name: str, data: Any) -> Path:
        """Write ``name`` (indented JSON) atomically: a crash leaves the old file or the new."""
        target = self.path / name
        tmp = target.with_suffix(target.suffix + ".tmp")
        tmp.write_text(json.dumps(data, indent=2, default=str, allow_nan=False), encoding="utf-8")
        tmp.replace(target)
        return target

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
        StepAgentError
            When another process holds it (that agent is running this test).
        """
        fd = os.open(self.path / "LOCK", os.O_RDWR | os.O_CREAT, 0o640)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise StepAgentError(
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
        except StepAgentError:
            return True

    def state(self) -> RunState | None:
        """The last state in the journal (``None`` when the journal is empty)."""
        states = [r for r in Journal.read(self.journal) if r.get("event") == "state"]
        return RunState(states[-1]["state"]) if states else None

    def finished(self) -> bool:
        """The journal ends in a final state (DONE, ABORTED, FAILED)."""
        return self.state() in FINAL

    @staticmethod
    def unfinished(runs: Path) -> list[RunDir]:
        """Run directories under ``runs`` whose journal does not end in a final state and
        whose agent is gone (no process holds the lock)."""
        if not runs.is_dir():
            return []
        out = []
        for p in sorted(runs.iterdir()):
            rd = RunDir(p)
            if rd.journal.is_file() and not rd.finished() and not rd.alive():
                out.append(rd)
        return out
