"""Fault: power lost mid-write — a torn journal, a binary one, one naming a state this
agent does not know, a directory whose plan is unreadable.

Recovery closes and marks a torn last line before it appends, reads past a line it
cannot understand (with a warning), and sets aside a directory it cannot read; one bad
directory never stops the recovery of the others, nor a later run.
"""

from __future__ import annotations

import asyncio
import errno
import json
import os
from pathlib import Path

import pytest

from agent.run import Journal, ReturnStatus, RunDir, RunState, recover_all
from agent.run.record import journal as journal_module
from agent.run.record.events import HeartbeatEvent, InitialEvent, StateEvent, TornTailEvent

from .deadrun import dead_run
from .harness import open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


def disarms(rd: RunDir) -> int:
    """How often the journal disarmed the DCS watchdog (count 0)."""
    return sum(isinstance(e, HeartbeatEvent) and e.value == 0 for e in Journal.read(rd.journal))


async def test_a_torn_journal_is_closed_marked_and_recovered_once(tmp_path: Path) -> None:
    """The journal cut mid-line: recovery marks the torn tail, walks the OP back, ends in
    a readable ABORTED — and the next scan finds nothing to recover (no second disarm)."""
    async with asyncio.timeout(60), rig(open_loop_plant()) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        dead = await dead_run(r, tmp_path, plan)
        with dead.rd.journal.open("ab") as fh:
            fh.write(b'{"event": "intent", "node": "TIC-101.OP", "val')  # power lost here
        first = await recover_all(tmp_path, r.dcs, r.clock, r.keys)
        second = await recover_all(tmp_path, r.dcs, r.clock, r.keys)
        assert r.plant.value("TIC-101.OP") == pytest.approx(dead.initial)
    (rec,) = first.recovered
    assert rec.state is RunState.ABORTED
    assert [x.status for x in rec.returns] == [ReturnStatus.RETURNED]
    read = Journal.load(dead.rd.journal)
    (warning,) = read.warnings  # the torn line stays, closed, and is skipped when read
    assert "journal.jsonl:8: skipped" in warning
    torn = [e for e in read.events if isinstance(e, TornTailEvent)]
    assert [t.torn for t in torn] == ['{"event": "intent", "node": "TIC-101.OP", "val']
    assert dead.rd.state() is RunState.ABORTED
    assert second.recovered == ()
    assert disarms(dead.rd) == 1


@pytest.mark.parametrize(
    "garbage",
    [
        b"\x00\xff\xfe binary \x89PNG\r\n",
        json.dumps({"event": "state", "state": "EXPLODED", "reason": "?", "t": "x"}).encode()
        + b"\n",
        json.dumps({"event": "teleport", "t": "2026-01-05T07:00:00+00:00"}).encode() + b"\n",
    ],
    ids=["binary", "unknown state", "unknown event"],
)
async def test_an_unreadable_line_is_skipped_with_a_warning(tmp_path: Path, garbage: bytes) -> None:
    """A line this agent cannot read is skipped (and named in the warnings); the rest of
    the journal is read and the run recovered."""
    async with asyncio.timeout(60), rig(open_loop_plant()) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        dead = await dead_run(r, tmp_path, plan)
        with dead.rd.journal.open("ab") as fh:
            fh.write(garbage)
        assert len(Journal.load(dead.rd.journal).warnings) == 1
        scan = await recover_all(tmp_path, r.dcs, r.clock, r.keys)
        assert r.plant.value("TIC-101.OP") == pytest.approx(dead.initial)
    (rec,) = scan.recovered
    assert rec.state is RunState.ABORTED


async def test_an_unreadable_directory_is_set_aside_and_the_others_recovered(
    tmp_path: Path,
) -> None:
    """One run directory whose plan.json is not JSON beside a good dead run: the bad one
    is set aside with one line, the good one recovered."""
    async with asyncio.timeout(60), rig(open_loop_plant()) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        broken = await dead_run(r, tmp_path, plan, moved_to=52.0)
        (broken.rd.path / "plan.json").write_text("{ not json")
        good = await dead_run(r, tmp_path, plan, moved_to=56.0)
        scan = await recover_all(tmp_path, r.dcs, r.clock, r.keys)
        assert r.plant.value("TIC-101.OP") == pytest.approx(good.initial)
    assert [x.run_dir for x in scan.recovered] == [good.rd]
    ((rd, why),) = scan.set_aside
    assert rd == broken.rd
    assert "not JSON" in why
    assert "\n" not in why
    last = [e for e in Journal.read(good.rd.journal) if isinstance(e, StateEvent)][-1]
    assert last.state is RunState.ABORTED


@pytest.mark.parametrize("damage", ["plan of another version", "journal naming another MV"])
async def test_an_odd_directory_never_stops_the_recovery_of_the_others(
    tmp_path: Path, damage: str
) -> None:
    """A plan.json that is JSON but not a plan of this version, or a journal naming an MV
    its plan does not: that directory is set aside, the other dead run recovered."""
    async with asyncio.timeout(90), rig(open_loop_plant()) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        odd = await dead_run(r, tmp_path, plan, arm=False)
        good = await dead_run(r, tmp_path, plan, arm=False, moved_to=56.0)
        if damage == "plan of another version":
            path = odd.rd.path / "plan.json"
            data = json.loads(path.read_text())
            data["scan_interval_s"] = data.pop("scan_s")
            path.write_text(json.dumps(data))
        else:
            journal = Journal(odd.rd.journal)
            journal.append(InitialEvent("FIC-101.SP", 1.0, r.clock.now()))
            journal.close()
        scan = await recover_all(tmp_path, r.dcs, r.clock, r.keys)
        assert r.plant.value("TIC-101.OP") == pytest.approx(good.initial)
    assert [x.run_dir for x in scan.recovered] == [good.rd]
    assert [rd for rd, _ in scan.set_aside] == [odd.rd]


async def test_a_journal_that_cannot_be_reopened_does_not_stop_the_return(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Power lost mid-record on a disk now full: the torn line cannot be closed (ENOSPC)
    so the journal cannot be opened for append — recovery walks the OP back anyway."""
    async with asyncio.timeout(90), rig(open_loop_plant()) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        dead = await dead_run(r, tmp_path, plan)
        with dead.rd.journal.open("ab") as fh:
            fh.write(b'{"event": "intent", "node": "TIC-1')
        monkeypatch.setattr(journal_module, "os", _FullDisk())
        scan = await recover_all(tmp_path, r.dcs, r.clock, r.keys)
        assert r.plant.value("TIC-101.OP") == pytest.approx(dead.initial)
    (rec,) = scan.recovered
    assert [x.status for x in rec.returns] == [ReturnStatus.RETURNED]


class _FullDisk:
    """``os`` for the journal module, with every write to a journal failing ENOSPC."""

    def __getattr__(self, attr: str) -> object:
        if attr == "write":
            return self._write
        return getattr(os, attr)

    @staticmethod
    def _write(fd: int, data: bytes) -> int:
        if os.readlink(f"/proc/self/fd/{fd}").endswith("journal.jsonl"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return os.write(fd, data)
