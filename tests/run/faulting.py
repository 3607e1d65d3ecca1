"""One fault-run helper: the open-loop plan on the served heater, faults at plant times.

Every fault test uses it, so each asserts the same things of the data: what was recorded
up to the fault is kept.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient

from agent.run import AbortCause, Journal, RunOutcome, RunState
from agent.run.record.events import Event, IntentEvent, StateEvent
from agent.run.record.recorder import Recorder
from agent.run.tasks import Progress
from agent.sim import Plant

from .harness import Rig, open_loop_plant, rig

FAULT_AFTER_S = 1200.0  # plant time into the test when the fault comes, s
Action = Callable[[], Awaitable[None]]


@dataclass(frozen=True)
class Faulted:
    """A run with faults, and what the tests look at afterwards."""

    out: RunOutcome
    plant: Plant
    op0: float  # TIC-101.OP before the test
    t: float  # plant time of the (first) fault, s since the plant's start
    final: Plant  # the plant served at the end (another one after a restart to defaults)

    @property
    def cause(self) -> AbortCause:
        assert self.out.abort is not None
        return self.out.abort.cause

    def data(self) -> pd.DataFrame:
        return Recorder.read(self.out.run_dir.data)

    def last_row_s(self) -> float:
        """Plant time of the last recorded scan, s since the plant's start."""
        elapsed: float = (self.data()["time"].iloc[-1] - self.plant.start).total_seconds()
        return elapsed

    def events(self) -> list[Event]:
        """The run's journal."""
        return Journal.read(self.out.run_dir.journal)

    def writes_after_returning(self) -> list[IntentEvent]:
        records = Journal.read(self.out.run_dir.journal)
        start = next(
            i
            for i, x in enumerate(records)
            if isinstance(x, StateEvent) and x.state is RunState.RETURNING
        )
        return [x for x in records[start:] if isinstance(x, IntentEvent)]


async def run_with_faults(
    tmp_path: Path,
    faults: Callable[[Rig], list[tuple[float, Action]]],
    *,
    stop: asyncio.Event | None = None,
    serve: dict[str, Any] | None = None,
    fault_after_s: float = FAULT_AFTER_S,
    progress: Callable[[Progress], None] | None = None,
    **plan_changes: Any,
) -> Faulted:
    """The open-loop plan on the settled heater, with ``faults(rig)``'s actions at their
    plant times after the fault time (``fault_after_s`` into the test); ``serve`` goes
    to the simulated server, and ``progress`` (when given) gets every progress report."""
    plant = open_loop_plant()
    async with rig(plant, **(serve or {})) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", **plan_changes)
        # "Into the test": from the first move, after the run's baseline.
        op0, t = plant.value("TIC-101.OP"), plant.t_s + plan.baseline_duration_s() + fault_after_s
        for dt, action in faults(r):
            r.at(t + dt, action)
        async with asyncio.timeout(120):
            out = await r.execute(plan, tmp_path, stop=stop, progress=progress)
        final = r.plant
    result = Faulted(out, plant, op0, t, final)
    assert result.last_row_s() >= t - plan.scan_s, "the data up to the fault are kept"
    return result


def now(fn: Callable[[], object]) -> Action:
    """An action that calls a plain function."""

    async def act() -> None:
        fn()

    return act


def answered_as(
    monkeypatch: pytest.MonkeyPatch, node: str, answer: Callable[[ua.DataValue], ua.DataValue]
) -> list[bool]:
    """From the switch's ``True`` on (the list returned, ``False`` at first), every read
    of ``node``'s value is answered ``answer(dv)``, ``dv`` the server's own answer."""
    on = [False]
    original = UaClient.read

    async def read(client: UaClient, params: ua.ReadParameters) -> list[ua.DataValue]:
        got: list[ua.DataValue] = await original(client, params)
        if not on[0]:
            return got
        return [
            answer(dv)
            if rv.NodeId.Identifier == node and rv.AttributeId == ua.AttributeIds.Value
            else dv
            for rv, dv in zip(params.NodesToRead, got, strict=True)
        ]

    monkeypatch.setattr(UaClient, "read", read)
    return on


def switched_on_at_start(on: list[bool]) -> Callable[[Rig], list[tuple[float, Action]]]:
    """The faults of :func:`run_with_faults`: the switch ``on`` set as the fault comes."""

    def faults(r: Rig) -> list[tuple[float, Action]]:
        del r

        async def start() -> None:
            on[0] = True

        return [(0.0, start)]

    return faults
