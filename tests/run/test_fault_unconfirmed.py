"""Fault: a write whose outcome is unknown — the reply lost after the DCS applied it (or
before it did), or a read-back that differs only by the node's precision (a Float32 OP).

Such a write is in flight: the MV may hold either value, and neither is an operator's.
The run goes on, settles the write from the next read, and at the end the MV is walked
back to its value before the test.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient
from asyncua.ua import uaerrors

from agent.errors import PlantRejectedError
from agent.run import AbortCause, ReturnStatus, RunState
from agent.run.record.events import (
    IntentEvent,
    ResolvedEvent,
    StateEvent,
    UnconfirmedEvent,
    WrittenEvent,
)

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
    original = UaClient.write
    count = [0]
    lost: list[int] = []

    async def write(self: UaClient, params: ua.WriteParameters) -> list[ua.StatusCode]:
        mine = params.NodesToWrite[0].NodeId.Identifier == "TIC-101.OP"
        count[0] += mine
        if mine and count[0] in writes:
            lost.append(count[0])
            if applied:
                await original(self, params)
            raise TimeoutError("the reply was lost")
        answer: list[ua.StatusCode] = await original(self, params)
        return answer

    monkeypatch.setattr(UaClient, "write", write)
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


def patch_ua_write(
    monkeypatch: pytest.MonkeyPatch, after: Callable[[int], Awaitable[None]]
) -> None:
    """Every agent write of TIC-101.OP is applied, then ``after(n)`` runs (n counts them)."""
    original = UaClient.write
    count = [0]

    async def write(self: UaClient, params: ua.WriteParameters) -> list[ua.StatusCode]:
        answer: list[ua.StatusCode] = await original(self, params)
        if params.NodesToWrite[0].NodeId.Identifier == "TIC-101.OP":
            count[0] += 1
            await after(count[0])
        return answer

    monkeypatch.setattr(UaClient, "write", write)


async def test_a_write_answered_with_a_service_fault_is_in_flight(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The DCS applies the first OP write, then the request is answered BadServerHalted
    (its OPC UA server going down): that answers the request, not the write — in flight,
    settled as the agent's, and the OP walked back at the end."""

    async def halted(n: int) -> None:
        if n == 1:
            raise uaerrors.BadServerHalted()

    patch_ua_write(monkeypatch, halted)
    stop = asyncio.Event()
    f = await run_with_faults(tmp_path, stop_after(stop, 0.0), stop=stop, fault_after_s=600.0)
    assert_returned_without_takeover(f)
    assert [e.reason for e in f.events() if isinstance(e, UnconfirmedEvent)] == [
        "sent, answered BadServerHalted"
    ]


async def test_a_read_back_refused_by_status_is_in_flight(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The first OP write lands; the Read of its read-back is refused (a bad service
    status): the write did land — in flight, not 'not applied' — and the OP goes back."""

    def faults(r: Rig) -> list[tuple[float, Action]]:
        real = r.dcs.read
        state = {"armed": False, "done": False}

        async def armed(n: int) -> None:
            state["armed"] = n == 1

        async def read(tags: Any, **options: Any) -> Any:
            if state["armed"] and not state["done"] and list(tags) == ["TIC-101.OP"]:
                state["done"] = True
                raise PlantRejectedError("TIC-101.OP", "BadTooManyOperations", "read")
            return await real(tags, **options)

        patch_ua_write(monkeypatch, armed)
        monkeypatch.setattr(r.dcs, "read", read)
        return stop_after(stop, 600.0)(r)

    stop = asyncio.Event()
    f = await run_with_faults(tmp_path, faults, stop=stop, fault_after_s=0.0)
    assert_returned_without_takeover(f)
    assert [e.node for e in f.events() if isinstance(e, UnconfirmedEvent)] == ["TIC-101.OP"]


async def test_the_operators_value_read_back_right_after_a_write_is_a_takeover(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The operator writes TIC-101.OP = 57 just after the agent's second move lands,
    before its read-back: the read-back 57 is the operator's, the test ends mv_changed,
    and the agent never writes again (nothing outside 40 .. 60, nothing over 57)."""
    rigs: list[Rig] = []

    async def operator(n: int) -> None:
        if n == 2:
            await rigs[0].server.operator_write("TIC-101.OP", 57.0)

    def faults(r: Rig) -> list[tuple[float, Action]]:
        rigs.append(r)
        patch_ua_write(monkeypatch, operator)
        return []

    f = await run_with_faults(tmp_path, faults, fault_after_s=0.0)
    assert f.cause is AbortCause.MV_CHANGED, f.out.reason
    assert "read back 57" in f.out.reason
    assert [x.status for x in f.out.returns] == [ReturnStatus.OPERATOR]
    intents = [e.value for e in f.events() if isinstance(e, IntentEvent)]
    assert len(intents) == 2
    assert f.final.value("TIC-101.OP") == 57.0


async def test_bad_quality_on_the_mode_is_not_a_takeover(tmp_path: Path) -> None:
    """TIC-101.MODE goes Bad (the loop still in MAN): the test ends bad_quality, and the
    OP — not the operator's — is walked back once the mode reads good again."""

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def bad() -> None:
            await r.server._m_status("TIC-101.MODE", False)

        async def good() -> None:
            await r.server._m_status("TIC-101.MODE", True)

        return [(0.0, bad), (60.0, good)]

    f = await run_with_faults(tmp_path, faults)
    assert f.cause is AbortCause.BAD_QUALITY, f.out.reason
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)


async def test_a_move_the_dcs_never_takes_is_dropped_at_the_end_not_retried_past_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """From 20 min into a one-hour test, the DCS answers every OP write that does not
    bring the OP nearer its value before the test with a service fault, without applying
    it. Each such move is in flight, settled as the agent's, and tried again next scan;
    none is tried past the planned end, where the test ends and the OP is walked back (the
    way back's writes go through). Before, the writer retried the move each scan for as
    long as the DCS refused it, holding the OP displaced past the test's end and past the
    approved window: nothing else ends the test, since the connection is up and every
    value good."""
    original = UaClient.write
    rigs: list[Rig] = []
    refused: list[float] = []

    async def write(self: UaClient, params: ua.WriteParameters) -> list[ua.StatusCode]:
        request = params.NodesToWrite[0]
        if rigs and request.NodeId.Identifier == "TIC-101.OP":
            plant = rigs[0].plant
            value = float(request.Value.Value.Value)
            start = plant_op0[0]
            if abs(value - start) >= abs(plant.value("TIC-101.OP") - start) - 1e-9:
                refused.append(value)
                raise uaerrors.BadTooManyOperations()
        answer: list[ua.StatusCode] = await original(self, params)
        return answer

    monkeypatch.setattr(UaClient, "write", write)
    plant_op0: list[float] = []

    def faults(r: Rig) -> list[tuple[float, Action]]:
        plant_op0.append(r.plant.value("TIC-101.OP"))

        async def refuse() -> None:
            rigs.append(r)

        return [(0.0, refuse)]

    f = await run_with_faults(tmp_path, faults, fault_after_s=1200.0, max_duration_s=3600.0)
    assert f.out.state is RunState.DONE, f.out.reason
    assert refused, "no move was refused: the fault did not come"
    events = f.events()
    returning = next(
        e for e in events if isinstance(e, StateEvent) and e.state is RunState.RETURNING
    )
    schedule = json.loads((f.out.run_dir.path / "schedule.json").read_text())
    (only,) = schedule.values()
    planned_end_s = only["starts_at_s"] + math.ceil(only["duration_s"] / 6.0 - 1e-9) * 6.0
    first_scan = f.data()["time"].iloc[0].to_pydatetime()
    # The way back starts at the planned end (its last row a scan later), not when the
    # DCS takes the move; no move of the signal is sent from the planned end on.
    ended_s = (returning.t - first_scan).total_seconds()
    assert planned_end_s <= ended_s <= planned_end_s + 6.0
    sent_s = [
        (e.t - first_scan).total_seconds()
        for e in events
        if isinstance(e, IntentEvent) and not e.returning
    ]
    assert max(sent_s) < planned_end_s
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.final.value("TIC-101.OP") == pytest.approx(f.op0)
