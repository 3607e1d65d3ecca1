"""Fault: a DCS whose live values carry a ServerTimestamp only (no SourceTimestamp: a
gateway polling devices that stamp nothing, another stack's habit), or no timestamp.

The gate's history window ends at the DCS's time of its live values: the source
timestamps' latest, else the server timestamps'. Only a server that sends neither is
refused, saying so.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient

from agent.run import AbortCause, ReturnStatus, RunState

from .harness import open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


def stamps_dropped(monkeypatch: pytest.MonkeyPatch, *, server_too: bool) -> None:
    """Every read of a plant node (a string NodeId) answers without its SourceTimestamp
    (and, with ``server_too``, without its ServerTimestamp)."""
    original = UaClient.read

    async def read(client: UaClient, params: ua.ReadParameters) -> list[ua.DataValue]:
        answer: list[ua.DataValue] = await original(client, params)
        out = []
        for rv, dv in zip(params.NodesToRead, answer, strict=True):
            if isinstance(rv.NodeId.Identifier, str):
                server = None if server_too else dv.ServerTimestamp
                dv = ua.DataValue(dv.Value, dv.StatusCode, ServerTimestamp=server)
            out.append(dv)
        return out

    monkeypatch.setattr(UaClient, "read", read)


async def test_a_dcs_sending_server_timestamps_only_is_tested(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Live values with a ServerTimestamp only: the gate reads its history up to the
    DCS's time, the test runs to the operator's STOP and the OP is walked back. Before,
    the gate refused the server ("no source timestamps"): no test could run on it."""
    stamps_dropped(monkeypatch, server_too=False)
    plant = open_loop_plant()
    stop = asyncio.Event()
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", run={"baseline_s": 60.0, "heartbeat": None})

        async def end() -> None:
            stop.set()

        r.at(plant.t_s + 600.0, end)
        op0 = plant.value("TIC-101.OP")
        out = await r.execute(plan, tmp_path, stop=stop)
        assert r.plant.value("TIC-101.OP") == pytest.approx(op0)
    assert out.state is RunState.ABORTED, out.reason
    assert out.abort is not None
    assert out.abort.cause is AbortCause.OPERATOR_ABORT, out.abort.message
    assert [x.status for x in out.returns] == [ReturnStatus.RETURNED]


async def test_a_dcs_sending_no_timestamp_is_refused_at_the_gate(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Live values with no timestamp at all: the run ends at its gate, nothing moved,
    the reason naming the missing timestamps (no window of history can be placed on the
    DCS's clock)."""
    stamps_dropped(monkeypatch, server_too=True)
    plant = open_loop_plant()
    async with asyncio.timeout(120), rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", run={"baseline_s": 60.0, "heartbeat": None})
        op0 = plant.value("TIC-101.OP")
        out = await r.execute(plan, tmp_path)
        assert r.plant.value("TIC-101.OP") == op0
    assert out.state in (RunState.ABORTED, RunState.FAILED), out.reason
    assert "no source or server timestamps" in out.reason
    assert [x.status for x in out.returns] == [ReturnStatus.UNMOVED]
