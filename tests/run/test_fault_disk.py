"""Fault: the disk fills (ENOSPC) mid-test — the journal, or the data file.

Nothing is written to the plant unjournalled: the move whose intent cannot be journalled
is not sent, and the test ends. The way back does not wait on the disk: the MV is walked
back with the journal failing, and the failure is reported.
"""

from __future__ import annotations

import asyncio
import errno
import os
from pathlib import Path

import pytest

from agent.run import AbortCause, ReturnStatus, RunState
from agent.run.record import journal as journal_module
from agent.run.record import recorder as recorder_module
from agent.run.record.recorder import Recorder

from .faulting import Action, now, run_with_faults
from .harness import Rig, open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


def fill_disk(monkeypatch: pytest.MonkeyPatch, module: object, name: str) -> Action:
    """An action after which every ``os.write`` (or ``os.fsync``) of ``module`` to a file
    named ``name`` fails with ENOSPC."""
    real_write, real_fsync = os.write, os.fsync

    def full(fd: int) -> bool:
        try:
            return os.readlink(f"/proc/self/fd/{fd}").endswith(name)
        except OSError:
            return False

    def write(fd: int, data: bytes) -> int:
        if full(fd):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    def fsync(fd: int) -> None:
        if full(fd):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    class _Os:
        def __getattr__(self, attr: str) -> object:
            return {"write": write, "fsync": fsync}.get(attr) or getattr(os, attr)

    return now(lambda: monkeypatch.setattr(module, "os", _Os()))


async def test_a_full_disk_under_the_journal_ends_the_test_and_the_mv_still_returns(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """ENOSPC on journal.jsonl: the next move is refused unjournalled (record_failed), the
    OP is walked back although nothing more can be journalled, and the outcome says so."""

    def faults(r: Rig) -> list[tuple[float, Action]]:
        return [(0.0, fill_disk(monkeypatch, journal_module, "journal.jsonl"))]

    f = await run_with_faults(tmp_path, faults)
    assert f.cause is AbortCause.RECORD_FAILED, f.out.reason
    assert f.out.state is RunState.FAILED
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)
    assert "journal" in f.out.reason
    # On disk the journal stops at the fault: the next start takes the run up again.
    assert not f.out.run_dir.finished()


async def test_a_full_disk_under_the_data_file_ends_the_test_and_returns_the_mv(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """ENOSPC on data.csv: the test ends (record_failed, not a traceback), the OP is
    walked back and the journal, still writable, says FAILED with the return."""

    def faults(r: Rig) -> list[tuple[float, Action]]:
        return [(0.0, fill_disk(monkeypatch, recorder_module, "data.csv"))]

    f = await run_with_faults(tmp_path, faults)
    assert f.cause is AbortCause.RECORD_FAILED, f.out.reason
    assert "data.csv" in f.out.reason
    assert f.out.state is RunState.FAILED
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)
    last = f.events()[-1].to_record()
    assert last["state"] == "FAILED"
    assert last["returns"][0]["status"] == "returned"


async def test_a_full_disk_at_the_first_scan_ends_the_run_with_nothing_moved(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """data.csv cannot take even its first row: the run ends FAILED record_failed (no
    traceback), the OP never moved, the watchdog it had just armed disarmed."""

    def full(self: Recorder, when: object, readings: object, **_: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Recorder, "record", full)
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with asyncio.timeout(60), rig(plant) as r:
        out = await r.execute(r.plan("heater_tic101_open_loop.yaml"), tmp_path)
    assert out.state is RunState.FAILED
    assert out.abort is not None
    assert out.abort.cause is AbortCause.RECORD_FAILED
    assert [x.status for x in out.returns] == [ReturnStatus.UNMOVED]
    assert plant.value("TIC-101.OP") == op0
    assert plant.watchdog is not None
    assert plant.watchdog.count == 0
