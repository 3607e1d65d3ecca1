"""A write the network delivers late, over a fault proxy the test drives: the move's
bytes are held (and the link with them), the agent reconnects on a new session and reads
the MV at its old value — then the held bytes land the write. The MV is never left away
from its initial value, and the late landing is never called the operator's."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from agent.dcs.connect import ConnectionTiming
from agent.run import AbortCause, Journal, RunState
from agent.run.kernel.returning import ReturnStatus
from agent.run.record.events import IntentEvent, ResolvedEvent
from agent.run.runner import RunOutcome

from ..faultproxy import WRITE_REQUEST, FaultProxy, is_request
from .faulting import now
from .harness import Rig, open_loop_plant, rig

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]

#: A held request is given up after 2 s of wall time (the gate's history reads get six
#: times that); the server keeps a session given up for 12 s: long enough for the held
#: bytes to be released while it lives.
FAST: ConnectionTiming = {"timeout_s": 2.0, "session_timeout_s": 12.0}


def _hold_the_next_write(proxy: FaultProxy) -> None:
    """From the next write of the OP on, the link is held (both ways)."""
    proxy.hold_from(lambda m: is_request(m, WRITE_REQUEST) and b"TIC-101.OP" in m)


async def _release(proxy: FaultProxy) -> None:
    for link in proxy.links:
        if link.held:
            await link.release()


def _status(out: RunOutcome, node: str) -> ReturnStatus:
    return next(o.status for o in out.returns if o.node == node)


async def _run(r: Rig, tmp_path: Path, **changes: object) -> RunOutcome:
    plan = r.plan("heater_tic101_open_loop.yaml", max_duration_s=3600.0, **changes)
    async with asyncio.timeout(120):
        return await r.execute(plan, tmp_path)


async def test_a_write_that_lands_after_its_session_was_replaced_is_the_agents_own(
    tmp_path: Path,
) -> None:
    """The move's write is held; the agent gives it up, reconnects, finds the OP at its
    old value and sends no other move of it while the old session may still deliver the
    write. 10 plant-minutes later the held bytes land it: the agent's own move, made late
    (journalled as resolved, ours), the test goes on and ends DONE with the OP back. Before,
    the agent re-sent the move, made the next ones, and the late landing was "the
    operator has taken over": ABORTED mv_changed, the OP left 4 % off."""
    plant = open_loop_plant()
    async with rig(plant, proxied=True, timing=FAST) as r:
        assert r.proxy is not None
        proxy = r.proxy
        op0 = plant.value("TIC-101.OP")
        t = plant.t_s + 600.0 + 600.0  # baseline, then ten minutes into the test
        r.at(t, now(lambda: _hold_the_next_write(proxy)))
        r.at(t + 600.0, lambda: _release(proxy))
        # No DCS watchdog here: a refresh held with the link would hold the disarm until
        # its session is gone (tests/run/test_late_writes.py holds that).
        out = await _run(r, tmp_path, run={"baseline_s": 600.0, "heartbeat": None})
        assert proxy.triggered.is_set(), "a write was held"
        assert out.state is RunState.DONE, out.reason
        assert plant.value("TIC-101.OP") == pytest.approx(op0)
        events = Journal.read(out.run_dir.journal)
        start = plant.start.timestamp() + t
        i = next(
            i
            for i, e in enumerate(events)
            if isinstance(e, IntentEvent) and e.t.timestamp() >= start
        )
        held = events[i]
        assert isinstance(held, IntentEvent)
        resolved = [e for e in events[i:] if isinstance(e, ResolvedEvent)]
        # Read back at the old value on the new session (ours: the value it replaced),
        # then found at the value written: the late landing, the agent's own.
        assert [e.value for e in resolved[:2]] == pytest.approx([held.replaces, held.value])
        assert all(e.ours for e in resolved[:2])
        # No other move of the OP was sent between the write given up and its landing.
        between = [e for e in events[i + 1 :] if isinstance(e, IntentEvent) and e.t < resolved[1].t]
        assert between == []
        assert _status(out, "TIC-101.OP") == ReturnStatus.RETURNED


async def test_an_mv_the_dcs_watchdog_put_back_during_an_outage_is_already_back(
    tmp_path: Path,
) -> None:
    """The link is held with a move's write in it (one from a test value), and new
    connections are refused for four plant-minutes: the DCS watchdog (60 s) puts the OP
    back to its value before the test. Reconnected, the agent ends the test
    connection_lost and finds the OP already_back, writing nothing to it; the write it
    gave up is watched until its session is gone (1 s here). Before: ABORTED mv_changed,
    "the operator has taken over", and the return reported `operator`."""
    plant = open_loop_plant()
    timing: ConnectionTiming = {"timeout_s": 2.0, "session_timeout_s": 1.0}
    async with rig(plant, proxied=True, timing=timing) as r:
        assert r.proxy is not None
        proxy = r.proxy
        op0 = plant.value("TIC-101.OP")
        t = plant.t_s + 600.0 + 600.0

        held_at: list[float] = []

        def refuse() -> None:  # from the moment the write is held
            held_at.append(plant.t_s)
            proxy.refuse()

        def outage() -> None:
            # The next write of the OP that moves it from a test value (not its initial).
            proxy.hold_from(
                lambda m: (
                    is_request(m, WRITE_REQUEST)
                    and b"TIC-101.OP" in m
                    and abs(plant.value("TIC-101.OP") - op0) > 1.0
                ),
                then=refuse,
            )

        def end_of_outage() -> None:
            if held_at and plant.t_s - held_at[0] >= 240.0:
                proxy.refuse(False)

        r.at(t, now(outage))
        for k in range(1, 60):
            r.at(t + 30.0 * k, now(end_of_outage))
        out = await _run(r, tmp_path, run={"baseline_s": 600.0, "connection_lost_s": 3600.0})
        assert out.abort is not None
        assert out.abort.cause is AbortCause.CONNECTION_LOST, out.abort
        assert "DCS watchdog" in out.abort.message
        assert _status(out, "TIC-101.OP") == ReturnStatus.ALREADY_BACK
        assert plant.value("TIC-101.OP") == pytest.approx(op0)
