"""Fault: a write whose outcome is unknown — the reply lost after the DCS applied it (or
before it did), or a read-back that differs only by the node's precision (a Float32 OP).

Such a write is in flight: the MV may hold either value, and neither is an operator's.
The run goes on, settles the write from the next read, and at the end the MV is walked
back to its value before the test.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from asyncua.common.node import Node

from agent.run import AbortCause, ReturnStatus, RunState
from agent.run.events import ResolvedEvent, UnconfirmedEvent, WrittenEvent

from .faulting import Action, Faulted, run_with_faults
from .harness import Rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


def stop_after(stop: asyncio.Event, dt_s: float) -> Callable[[Rig], list[tuple[float, Action]]]:
    """The operator stops the test ``dt_s`` after the fault time."""

    async def press() -> None:
        stop.set()

    return lambda r: [(dt_s, press)]


def assert_returned_without_takeover(f: Faulted) -> None:
    """Stopped by the operator, not by a takeover; the OP walked back to its start."""
    assert f.cause is AbortCause.OPERATOR_ABORT, f.out.reason
    assert f.out.state is RunState.ABORTED
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0, abs=1e-5)


async def test_a_float32_op_node_is_not_taken_for_an_operator(tmp_path: Path) -> None:
    """TIC-101.OP served as Float: every read-back is the value rounded to 24 bits, which
    the agent accepts at the node's precision; no write is even unconfirmed."""
    stop = asyncio.Event()
    f = await run_with_faults(
        tmp_path, stop_after(stop, 0.0), stop=stop, serve={"float32": {"TIC-101.OP"}}
    )
    assert_returned_without_takeover(f)
    assert not [e for e in f.events() if isinstance(e, UnconfirmedEvent)]
    assert len([e for e in f.events() if isinstance(e, WrittenEvent)]) > 3  # it moved


def lose_replies(monkeypatch: pytest.MonkeyPatch, *, applied: bool, writes: set[int]) -> list[int]:
    """The replies to the agent's TIC-101.OP writes numbered ``writes`` are lost, after the
    DCS applied them (``applied``) or before it did; returns the numbers lost."""
    original = Node.write_value
    count = [0]
    lost: list[int] = []

    async def write_value(self: Node, value: Any, varianttype: Any = None) -> None:
        mine = self.nodeid.Identifier == "TIC-101.OP"
        count[0] += mine
        if mine and count[0] in writes:
            lost.append(count[0])
            if applied:
                await original(self, value, varianttype)
            raise TimeoutError("the reply was lost")
        await original(self, value, varianttype)

    monkeypatch.setattr(Node, "write_value", write_value)
    return lost


@pytest.mark.parametrize("applied", [True, False])
async def test_a_lost_reply_is_a_write_in_flight_not_a_takeover(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, applied: bool
) -> None:
    """The second and fifth OP writes lose their reply (the DCS applied them, or not): each
    is journalled unconfirmed, settled from the next read as one of the agent's values,
    and the test goes on until the operator stops it; the OP goes back."""
    lost = lose_replies(monkeypatch, applied=applied, writes={2, 5})
    stop = asyncio.Event()
    f = await run_with_faults(tmp_path, stop_after(stop, 0.0), stop=stop)
    assert lost == [2, 5]
    assert_returned_without_takeover(f)
    events = f.events()
    assert len([e for e in events if isinstance(e, UnconfirmedEvent)]) == 2
    settled = [e for e in events if isinstance(e, ResolvedEvent)]
    assert [e.ours for e in settled] == [True, True]


async def test_the_return_write_itself_in_flight_still_ends_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every OP write of the return loses its reply (applied): the walk settles each from
    the next read and the OP is confirmed back, the watchdog then disarmed."""
    stop = asyncio.Event()

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def press() -> None:
            lose_replies(monkeypatch, applied=True, writes=set(range(1, 100)))
            stop.set()

        return [(0.0, press)]

    f = await run_with_faults(tmp_path, faults, stop=stop)
    assert_returned_without_takeover(f)
    assert [e for e in f.events() if isinstance(e, UnconfirmedEvent)]
    assert "disarmed" in str(f.events()[-1].to_record().get("watchdog"))
