"""Fault: the DCS's clock is off from the agent's by more than a scan (no NTP on the
DCS network, a server set by hand) — its source timestamps, live and in its history,
run ahead of or behind the agent's scan grid all test long.

The scan grid is the agent's clock: a row holds what was read within its scan on that
clock, and the DCS's source times are kept beside it as evidence, never judged against
the agent's clock (a one-scan shift between them would be a one-scan error in every
deadtime). What the watched nodes did between scans is asked of the DCS in its own
clock: from the source time the last scan read to the one this scan read.
"""

from __future__ import annotations

import asyncio
from datetime import timedelta
from pathlib import Path

import pandas as pd
import pytest
from asyncua import ua
from asyncua.client.ua_session import UaSession
from asyncua.ua import uaerrors

from agent.run import AbortCause, ReturnStatus, RunState
from agent.run.record.recorder import Recorder
from agent.sim import Mode

from .harness import open_loop_plant, rig
from .test_fault_server_timestamp import stamps_dropped

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

OFF_S = 30.0  # how far the DCS's clock is off, s: five 6 s scans
AWAY_S = 602.0  # plant time into the run of the operator's AUTO and back, s


async def test_a_dcs_clock_ahead_of_the_agents_leaves_no_gap_in_the_data(tmp_path: Path) -> None:
    """The DCS's clock 30 s ahead of the agent's: every row holds its scan's values (no
    ``Gap`` cell), the source times show the DCS's clock, the test runs to its stop and
    the OP is walked back. Before, every PV cell was a gap ("its source time is 30 s
    after the scan's time")."""
    plant = open_loop_plant()
    stop = asyncio.Event()
    async with asyncio.timeout(120), rig(plant, clock_offset_s=OFF_S) as r:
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
    df = Recorder.read(out.run_dir.data)
    statuses = df[[c for c in df.columns if c.endswith(".status")]]
    gaps = statuses.apply(lambda col: col.str.startswith("Gap")).to_numpy()
    assert not gaps.any(), statuses[gaps.any(axis=1)].iloc[0].to_dict()
    assert df["TIC-101.PV"].notna().all()
    ahead = (pd.to_datetime(df["TIC-101.PV.source_time"], utc=True) - df["time"]).dt.total_seconds()
    assert ahead.iloc[-1] == pytest.approx(OFF_S)  # the evidence: the DCS's own clock


@pytest.mark.parametrize(
    ("off_s", "source_stamps"),
    [(OFF_S, True), (-OFF_S, True), (-OFF_S, False)],
    ids=["ahead", "behind", "behind-server-timestamps-only"],
)
async def test_without_a_subscription_a_change_between_scans_is_seen_on_the_dcs_clock(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, off_s: float, source_stamps: bool
) -> None:
    """A DCS that refuses subscriptions, its clock 30 s ahead of or behind the agent's
    (its live values with a source timestamp, or a server timestamp only): TIC-101 in
    AUTO for one second between two scans that both read MAN still ends the test
    ``mode_changed`` "and back" at the DCS's time of the change, the OP left to the
    operator. Before, the history was read for the interval on the agent's clock: ahead,
    the interval the DCS had stamped 30 s before (the OP the loop moved seen first:
    ``mv_changed``); behind, an interval the DCS had not reached yet, so the change was
    never read."""
    if not source_stamps:
        stamps_dropped(monkeypatch, server_too=False)
    plant = open_loop_plant()
    stop = asyncio.Event()
    async with asyncio.timeout(120), rig(plant, clock_offset_s=off_s) as r:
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
    away_at = plant.start + timedelta(seconds=start + AWAY_S + off_s)  # the DCS's stamp
    assert out.abort is not None
    assert out.abort.cause is AbortCause.MODE_CHANGED, out.abort.message
    assert f"went to AUTO at {away_at:%H:%M:%S}.000 and back" in out.abort.message
    assert [x.status for x in out.returns] == [ReturnStatus.OPERATOR]


@pytest.mark.parametrize("answer", ["BadTooManyOperations", "BadNoData"])
async def test_a_history_read_refused_once_leaves_the_watch_reading_history(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, answer: str
) -> None:
    """A DCS without subscriptions answers one of the watch's history reads
    BadTooManyOperations (busy for a moment) or BadNoData (another stack's "nothing in
    that window"): the watch reads that window again with the next scan, and TIC-101's
    AUTO and back between two later scans still ends the test ``mode_changed``. Before,
    any refused history read was taken for a DCS without history: changes between scans
    went unseen for the rest of the test (``mv_changed`` on the OP the loop moved)."""
    original = UaSession.history_read
    armed = [False]

    async def history_read(
        session: UaSession, params: ua.HistoryReadParameters
    ) -> list[ua.HistoryReadResult]:
        if armed[0]:
            armed[0] = False
            raise getattr(uaerrors, answer)()
        results: list[ua.HistoryReadResult] = await original(session, params)
        return results

    monkeypatch.setattr(UaSession, "history_read", history_read)
    plant = open_loop_plant()
    stop = asyncio.Event()
    async with asyncio.timeout(120), rig(plant) as r:
        r.server.refuse_subscriptions()
        plan = r.plan("heater_tic101_open_loop.yaml", run={"baseline_s": 60.0, "heartbeat": None})
        start = plant.t_s

        async def arm() -> None:
            armed[0] = True

        async def away() -> None:
            await r.server.set_mode_as_operator("TIC-101", Mode.AUTO)

        async def back() -> None:
            await r.server.set_mode_as_operator("TIC-101", Mode.MAN)

        async def end() -> None:
            stop.set()

        r.at(start + 30.0, arm)  # the OP window of its first move, at 60 s
        r.at(start + AWAY_S, away)
        r.at(start + AWAY_S + 1.0, back)
        r.at(start + 900.0, end)
        out = await r.execute(plan, tmp_path, stop=stop)
    assert not armed[0], "no history read was refused: the fault did not come"
    assert out.abort is not None
    assert out.abort.cause is AbortCause.MODE_CHANGED, out.abort.message
    assert "went to AUTO at" in out.abort.message
    assert [x.status for x in out.returns] == [ReturnStatus.OPERATOR]
