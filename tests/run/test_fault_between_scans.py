"""Fault: the operator takes a loop and gives it back between two scans — both scan reads
show the mode the plan needs, but the subscription of the mode nodes saw the change.

The test ends ``mode_changed`` as a takeover, the message saying when the loop went and
that it came back, and the agent writes the MV no more (the operator has touched it).
"""

from __future__ import annotations

import asyncio
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
import yaml

from agent.run import AbortCause, ReturnStatus, RunState
from agent.run.record.recorder import Recorder
from agent.sim import Mode, WriteOutcome

from .harness import PLANS, open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

FIELDBUS_TAGS: dict[str, str] = yaml.safe_load(
    (PLANS / "fieldbus_tic101_open_loop.yaml").read_text()
)["tags"]
LAYOUTS: dict[str, tuple[str, dict[str, Any]]] = {
    "isa": ("heater_tic101_open_loop.yaml", {}),
    "fieldbus": (
        "fieldbus_tic101_open_loop.yaml",
        {"layout": "fieldbus", "node_ids": FIELDBUS_TAGS},
    ),
    # A DCS that stamps every node at every scan, the modes and the OP too (the watch
    # then gets a notification per node per scan, and catches up by their timestamps).
    "isa-restamped": ("heater_tic101_open_loop.yaml", {"restamp_held": True}),
}
AWAY_S = 602.0  # plant time into the run when the operator puts TIC-101 in AUTO and at
# once back in MAN (within one step of the plant: its controller never acted), between
# the scans at 600 and 606 s, s


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
async def test_a_mode_change_and_back_within_a_scan_ends_the_test(
    tmp_path: Path, layout: str
) -> None:
    """TIC-101 put in AUTO and straight back in MAN between two 6 s scans that both read
    MAN and the OP the agent set: ABORTED ``mode_changed`` "went to AUTO at HH:MM:SS.sss
    and back", the return leaves the OP to the operator, and no write reaches the plant
    after the change."""
    plant = open_loop_plant()
    name, serve = LAYOUTS[layout]
    writes: list[float] = []
    stop = asyncio.Event()
    async with asyncio.timeout(180), rig(plant, **serve) as r:
        plan = r.plan(name, run={"baseline_s": 60.0, "heartbeat": None})
        start = plant.t_s
        original = r.plant.write

        def write(name: str, value: float) -> WriteOutcome:
            if name.endswith(".OP") and r.plant.t_s >= start + AWAY_S:
                writes.append(r.plant.t_s)
            return original(name, value)

        r.plant.write = write  # type: ignore[method-assign]  # the test watches the writes

        async def away_and_back() -> None:
            await r.server.set_mode_as_operator("TIC-101", Mode.AUTO)
            await r.server.set_mode_as_operator("TIC-101", Mode.MAN)

        async def end() -> None:
            stop.set()  # without the watch, the test would go on: ended here

        r.at(start + AWAY_S, away_and_back)
        r.at(start + 900.0, end)
        out = await r.execute(plan, tmp_path, stop=stop)
    away_at = plant.start + timedelta(seconds=start + AWAY_S)
    df = Recorder.read(out.run_dir.data)
    modes = df["TIC-101.MODE"].dropna().unique()
    assert len(modes) == 1, modes  # every scan read the mode the plan needs
    assert out.state is RunState.ABORTED, out.reason
    assert out.abort is not None
    assert out.abort.cause is AbortCause.MODE_CHANGED, out.abort.message
    assert f"went to AUTO at {away_at:%H:%M:%S}.000 and back" in out.abort.message
    assert [x.status for x in out.returns] == [ReturnStatus.OPERATOR]
    assert writes == []


async def test_without_a_subscription_the_history_of_the_interval_shows_the_change(
    tmp_path: Path,
) -> None:
    """A DCS that refuses CreateSubscription: the mode nodes' history for each scan
    interval is read instead, and TIC-101 in AUTO for one second between two scans that
    both read MAN still ends the test ``mode_changed`` "and back" — not the ``mv_changed``
    its controller's one step in AUTO left on the OP — with the OP left to the operator."""
    plant = open_loop_plant()
    stop = asyncio.Event()
    async with asyncio.timeout(180), rig(plant) as r:
        r.server.refuse_subscriptions()
        plan = r.plan("heater_tic101_open_loop.yaml", run={"baseline_s": 60.0, "heartbeat": None})
        start = plant.t_s

        async def away() -> None:
            await r.server.set_mode_as_operator("TIC-101", Mode.AUTO)

        async def back() -> None:
            await r.server.set_mode_as_operator("TIC-101", Mode.MAN)

        async def end() -> None:
            stop.set()

        r.at(start + AWAY_S, away)
        r.at(start + AWAY_S + 1.0, back)
        r.at(start + 900.0, end)
        out = await r.execute(plan, tmp_path, stop=stop)
    away_at = plant.start + timedelta(seconds=start + AWAY_S)
    assert set(Recorder.read(out.run_dir.data)["TIC-101.MODE"].dropna()) == {0.0}  # MAN
    assert out.abort is not None
    assert out.abort.cause is AbortCause.MODE_CHANGED, out.abort.message
    assert f"went to AUTO at {away_at:%H:%M:%S}.000 and back" in out.abort.message
    assert [x.status for x in out.returns] == [ReturnStatus.OPERATOR]


async def test_the_watch_is_made_again_on_the_new_session_after_a_reconnect(
    tmp_path: Path,
) -> None:
    """The server away for 12 s (the client reconnects: a new session, the old one's
    subscription gone with it); a mode change and back between two scans afterwards is
    still seen: ``mode_changed`` "and back"."""
    plant = open_loop_plant()
    stop = asyncio.Event()
    async with asyncio.timeout(180), rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", run={"baseline_s": 60.0, "heartbeat": None})
        start = plant.t_s
        sessions: list[object] = []

        async def note() -> None:
            sessions.append(r.dcs._client)  # the agent's session (its asyncua client) now

        async def away_and_back() -> None:
            await note()
            await r.server.set_mode_as_operator("TIC-101", Mode.AUTO)
            await r.server.set_mode_as_operator("TIC-101", Mode.MAN)

        async def end() -> None:
            stop.set()

        r.at(start + 299.0, note)
        r.at(start + 300.0, r.server.network_down)
        r.at(start + 312.0, r.server.network_up)
        r.at(start + 330.0, note)
        r.at(start + AWAY_S, away_and_back)
        r.at(start + 900.0, end)
        out = await r.execute(plan, tmp_path, stop=stop)
    before, after, at_change = sessions
    assert before is not after, "the client reconnected: a new session"
    assert after is at_change, "the change came on the new session"
    assert out.abort is not None
    assert out.abort.cause is AbortCause.MODE_CHANGED, out.abort.message
    assert "went to AUTO at" in out.abort.message
    assert "and back" in out.abort.message
    assert [x.status for x in out.returns] == [ReturnStatus.OPERATOR]


async def test_a_run_ends_its_subscription_and_its_session_goes_on(tmp_path: Path) -> None:
    """The watch's subscription is ended on the server after the run's return, while the
    session stays for the next run (the service holds one for all its tests): a run
    leaves the DCS no subscription to keep notifying, nor one more toward its limit.
    Before, each run left its subscription on the session."""
    plant = open_loop_plant()
    stop = asyncio.Event()
    async with asyncio.timeout(180), rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", run={"baseline_s": 60.0, "heartbeat": None})
        during: list[int] = []

        async def end() -> None:
            during.append(r.server.client_subscriptions())
            stop.set()

        r.at(plant.t_s + 600.0, end)
        out = await r.execute(plan, tmp_path, stop=stop)
        assert out.state is RunState.ABORTED, out.reason  # stopped by the test
        assert during == [1]
        assert r.server.client_subscriptions() == 0
        assert r.server.open_sessions() == 1
