"""Fault: the writer paused (the connection lost while a move is retried each scan) — the
moves whose time passed meanwhile keep their minimum hold once it is back.

The remaining schedule shifts by the time the late move waited (each designed hold kept,
the signal's spectrum with it), the shift journalled; no two moves of an MV are ever
sent closer than its ``min_hold_s``.
"""

from __future__ import annotations

import asyncio
import itertools
from pathlib import Path

import pytest

from agent.run import AbortCause, Journal
from agent.run.record.events import ShiftEvent

from .fakes import T0
from .faulting import now, run_with_faults
from .harness import Rig

OUTAGE_S = 400.0  # over three designed moves (126 s apart), each held 60 s at least
FIRST_DUE_S = 82.0  # the first designed move in it, s after it began (882 - 800)


def _watch_writes(r: Rig, node: str, into: list[tuple[float, float]]) -> None:
    """Every client write of ``node`` the plant takes, as (plant time s, value)."""
    original = r.plant.write

    def write(name: str, value: float):  # type: ignore[no-untyped-def]  # the plant's own
        outcome = original(name, value)
        if name == node:
            into.append((r.plant.t_s, value))
        return outcome

    r.plant.write = write  # type: ignore[method-assign]  # the test watches the plant's writes


@pytest.mark.asyncio
@pytest.mark.integration
async def test_moves_overdue_after_an_outage_keep_their_minimum_hold(tmp_path: Path) -> None:
    """The server away for 400 s over several designed moves of TIC-101.OP: once it is
    back, each move waits out the 60 s minimum hold from the one before (none sent back
    to back), and the journal says the schedule shifted and by how much."""
    writes: list[tuple[float, float]] = []
    stop = asyncio.Event()
    f = await run_with_faults(
        tmp_path,
        lambda r: [
            (0.0, now(lambda: _watch_writes(r, "TIC-101.OP", writes))),
            (0.0, r.server.network_down),
            (OUTAGE_S, r.server.network_up),
            (OUTAGE_S + 600.0, now(stop.set)),
        ],
        stop=stop,
        fault_after_s=800.0,  # the moves designed for 882, 1008 and 1134 s fall in it
        run={"heartbeat": None, "connection_lost_s": 3600.0},
    )
    assert f.cause is AbortCause.OPERATOR_ABORT
    designed = [(t, v) for t, v in writes if t < f.t + OUTAGE_S + 600.0 - 1e-6]
    assert len(designed) >= 4, designed  # moves after the outage, so holds to judge
    gaps = [b[0] - a[0] for a, b in itertools.pairwise(designed)]
    assert min(gaps) >= 60.0 - 1e-6, designed
    shifts = [e for e in f.events() if isinstance(e, ShiftEvent)]
    assert shifts, "the shift is journalled"
    assert shifts[0].node == "TIC-101.OP"
    assert shifts[0].shift_s >= OUTAGE_S - FIRST_DUE_S - 1e-6  # landed once it was back


def test_a_shift_record_reads_back_as_written(tmp_path: Path) -> None:
    """A ``shift`` record goes to the journal and comes back the same event."""
    event = ShiftEvent("TIC-101.OP", 1872.0, 2190.0, 318.0, 318.0, "landed late", T0)
    journal = Journal(tmp_path / "journal.jsonl")
    journal.append(event)
    journal.close()
    assert Journal.read(tmp_path / "journal.jsonl") == [event]
