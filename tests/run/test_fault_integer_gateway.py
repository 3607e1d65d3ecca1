"""Fault: an MV whose node is an integer type (Int32), behind the real write gateway.

The guard checked the value asked against the approved limits; the gateway then sent the
value cast to the node's type (``round(value)`` for an integer node) and confirmed the
read-back against that cast: 58.6 approved as the high limit went out as 59. The guard
now checks the value the node will hold (``WriteGateway.held``).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest
from asyncua import ua
from asyncua.ua import uaerrors

from agent.dcs.client import Reading, SessionInfo
from agent.dcs.gateway import WriteGateway
from agent.errors import GuardRefusedError
from agent.run import Guard, Journal

from .fakes import T0, one_mv_plan

pytestmark = pytest.mark.asyncio


class _Node:
    async def get_child(self, path: Sequence[str]) -> Any:
        raise uaerrors.UaError("no ValuePrecision property")


class _UaClient:
    def __init__(self, dcs: IntDcs) -> None:
        self._dcs = dcs

    async def write(self, params: ua.WriteParameters) -> list[ua.StatusCode]:
        (request,) = params.NodesToWrite
        sent = request.Value.Value
        assert sent.VariantType is ua.VariantType.Int32
        self._dcs.sent.append(sent.Value)
        self._dcs.op = float(sent.Value)
        return [ua.StatusCode()]


class _Client:
    def __init__(self, dcs: IntDcs) -> None:
        self.uaclient = _UaClient(dcs)

    def get_node(self, nid: ua.NodeId) -> _Node:
        return _Node()


class IntDcs:
    """Just enough of a :class:`~agent.dcs.client.DcsClient` for the gateway: TIC-101.OP an
    Int32 node holding a whole number, TIC-101.MODE in MAN."""

    def __init__(self, op: float) -> None:
        self.op = op
        self.sent: list[int] = []
        self._timeout = 5.0
        self.lost = asyncio.Event()
        self._client = _Client(self)

    def node(self, tag: str) -> ua.NodeId:
        return ua.NodeId(tag, 2)

    def session(self) -> SessionInfo:
        return SessionInfo(1, 60.0)

    def _require(self) -> _Client:
        return self._client

    async def _read_raw(self, nodes: Sequence[ua.NodeId], *a: Any, **kw: Any) -> list[Any]:
        return [ua.DataValue(ua.Variant(round(self.op), ua.VariantType.Int32)) for _ in nodes]

    async def read(self, tags: Sequence[str], **kw: Any) -> dict[str, Reading]:
        values = {"TIC-101.OP": self.op, "TIC-101.MODE": 0.0}
        return {t: Reading(values[t], "Good", True, None) for t in tags}


async def test_a_value_rounded_for_an_integer_node_is_never_sent_outside_the_limits(
    tmp_path: Path,
) -> None:
    """Approved 40 .. 58.6 (max move 7.2), the OP at 55 on an Int32 node: the guard lets
    a move to 58.6 through — inside the limits as asked — and the gateway sends
    round(58.6) = 59, outside them, and confirms it (the read-back equals the cast). The
    guard's last value is then 59: the run goes on from outside its envelope."""
    plan = one_mv_plan(40.0, 58.6, 7.2)
    dcs = IntDcs(55.0)
    gw = WriteGateway(dcs)  # type: ignore[arg-type]  # the stub has what the gateway uses
    guard = Guard(plan, gw, Journal(tmp_path / "journal.jsonl"), now=lambda: T0)
    await guard.start()
    with contextlib.suppress(GuardRefusedError):  # refused: nothing sent, which is fine
        await guard.write("TIC-101.OP", 58.6)
    outside = [v for v in dcs.sent if not 40.0 <= v <= 58.6]
    assert not outside, (
        f"sent {outside} to TIC-101.OP, outside the approved 40 .. 58.6 "
        f"(asked 58.6; the guard's last value is now {guard.last['TIC-101.OP']:g})"
    )
