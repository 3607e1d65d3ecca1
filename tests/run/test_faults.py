"""Fault injection: each way a test ends early, against the simulated heater in lockstep.

Every test ends with the MV back at its value before the test — or untouched when the
operator took over — and the data recorded up to the fault kept.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.plan import Plan
from agent.run import AbortCause, Journal, ReturnStatus, RunOutcome, RunState, execute
from agent.run.recorder import Recorder
from agent.sim import Mode

from .harness import Rig, open_loop_plant, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

FAULT_AFTER_S = 1200.0  # plant time into the test when the fault comes, s


async def _run(r: Rig, plan: Plan, tmp_path: Path, **kwargs: Any) -> RunOutcome:
    async with asyncio.timeout(120):
        return await execute(plan, r.approval(plan), r.dcs, r.clock, tmp_path, **kwargs)


def _writes_after_returning(out: RunOutcome) -> list[dict[str, Any]]:
    records = Journal.read(out.run_dir.journal)
    start = next(i for i, x in enumerate(records) if x.get("state") == "RETURNING")
    return [x for x in records[start:] if x["event"] == "intent"]


def _data_reaches(out: RunOutcome, t_s: float, r: Rig) -> None:
    df = Recorder.read(out.run_dir.data)
    last = (df["time"].iloc[-1] - r.plant.start).total_seconds()
    assert last >= t_s, "the data up to the fault are kept"


async def test_cv_past_its_limit_aborts_and_returns_the_mv(tmp_path: Path) -> None:
    """A feed-flow step drives TIC-101.PV below 320 °C: abort, OP back to its start."""
    plant = open_loop_plant()
    async with rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        op0, t = plant.value("TIC-101.OP"), plant.t_s + FAULT_AFTER_S

        async def disturb() -> None:
            plant.inject_disturbance("feed_flow", 80.0)

        r.at(t, disturb)
        out = await _run(r, plan, tmp_path)
    assert out.state is RunState.ABORTED
    assert out.abort is not None
    assert out.abort.cause is AbortCause.CV_LIMIT
    assert out.abort.tag == "TIC-101.PV"
    assert [x.status for x in out.returns] == [ReturnStatus.RETURNED]
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
    df = Recorder.read(out.run_dir.data)
    assert df["TIC-101.PV"].min() < 320.0  # the breach itself is in the data
    _data_reaches(out, t, r)


async def test_operator_mode_change_ends_the_test_without_a_write(tmp_path: Path) -> None:
    """TIC-101 put in AUTO by the operator: abort, and the agent writes nothing more."""
    plant = open_loop_plant()
    async with rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        t = plant.t_s + FAULT_AFTER_S

        async def to_auto() -> None:
            plant.set_mode_as_operator("TIC-101", Mode.AUTO)

        r.at(t, to_auto)
        out = await _run(r, plan, tmp_path)
    assert out.state is RunState.ABORTED
    assert out.abort is not None
    assert out.abort.cause is AbortCause.MODE_CHANGED
    assert [x.status for x in out.returns] == [ReturnStatus.OPERATOR]
    assert "operator" in out.returns[0].message
    assert _writes_after_returning(out) == []
    assert plant.value("TIC-101.MODE") == Mode.AUTO
    _data_reaches(out, t, r)


async def test_operator_writing_the_mv_wins(tmp_path: Path) -> None:
    """The operator sets TIC-101.OP to 57 %: abort, the agent leaves it at 57 %."""
    plant = open_loop_plant()
    async with rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        t = plant.t_s + FAULT_AFTER_S

        async def operator() -> None:
            await r.server.operator_write("TIC-101.OP", 57.0)

        r.at(t, operator)
        out = await _run(r, plan, tmp_path)
    assert out.state is RunState.ABORTED
    assert out.abort is not None
    assert out.abort.cause is AbortCause.MV_CHANGED
    assert [x.status for x in out.returns] == [ReturnStatus.OPERATOR]
    assert _writes_after_returning(out) == []
    assert plant.value("TIC-101.OP") == 57.0
    _data_reaches(out, t, r)


async def test_bad_quality_for_too_many_scans_aborts(tmp_path: Path) -> None:
    """TIC-101.PV goes Bad: after the plan's number of scans, abort and return the OP."""
    plant = open_loop_plant()
    async with rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", run={"bad_scans": 3})
        op0, t = plant.value("TIC-101.OP"), plant.t_s + FAULT_AFTER_S

        async def bad() -> None:
            plant.set_bad("TIC-101.PV", True)

        r.at(t, bad)
        out = await _run(r, plan, tmp_path)
    assert out.abort is not None
    assert out.abort.cause is AbortCause.BAD_QUALITY
    assert out.state is RunState.ABORTED
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
    df = Recorder.read(out.run_dir.data)
    assert (df["TIC-101.PV.status"] == "BadSensorFailure").sum() == 4  # 3 tolerated, then out
    _data_reaches(out, t, r)


async def test_frozen_cv_aborts(tmp_path: Path) -> None:
    """TIC-101.PV stops changing: after frozen_s, abort and return the OP."""
    plant = open_loop_plant()
    async with rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", run={"frozen_s": 300.0})
        op0, t = plant.value("TIC-101.OP"), plant.t_s + FAULT_AFTER_S

        async def freeze() -> None:
            plant.freeze("TIC-101.PV", True)

        r.at(t, freeze)
        out = await _run(r, plan, tmp_path)
    assert out.abort is not None
    assert out.abort.cause is AbortCause.FROZEN
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
    df = Recorder.read(out.run_dir.data)
    last = (df["time"].iloc[-1] - plant.start).total_seconds()
    assert t + 300.0 <= last <= t + 300.0 + 2 * plan.scan_s


async def test_server_outage_longer_than_allowed_aborts_reconnects_and_returns(
    tmp_path: Path,
) -> None:
    """The server stops for 40 s (30 s allowed): abort, reconnect when it is back, return
    (before the DCS watchdog's 60 s)."""
    plant = open_loop_plant()
    async with rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", run={"connection_lost_s": 30.0})
        op0, t = plant.value("TIC-101.OP"), plant.t_s + FAULT_AFTER_S
        r.at(t, r.server.network_down)
        r.at(t + 40.0, r.server.network_up)
        out = await _run(r, plan, tmp_path)
    assert out.abort is not None
    assert out.abort.cause is AbortCause.CONNECTION_LOST
    assert out.state is RunState.ABORTED
    assert [x.status for x in out.returns] == [ReturnStatus.RETURNED]
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
    df = Recorder.read(out.run_dir.data)
    assert df["TIC-101.PV.status"].str.startswith("Gap").sum() >= 5
    _data_reaches(out, t, r)


async def test_outage_past_the_dcs_watchdog_leaves_the_return_to_the_dcs(
    tmp_path: Path,
) -> None:
    """Down for 3 min: the DCS watchdog (60 s) puts the loop back; the agent sees it and
    writes nothing."""
    plant = open_loop_plant()
    async with rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", run={"connection_lost_s": 30.0})
        op0, t = plant.value("TIC-101.OP"), plant.t_s + FAULT_AFTER_S
        r.at(t, r.server.network_down)
        r.at(t + 180.0, r.server.network_up)
        out = await _run(r, plan, tmp_path)
    assert out.abort is not None
    assert out.abort.cause is AbortCause.CONNECTION_LOST
    assert [x.status for x in out.returns] == [ReturnStatus.ALREADY_BACK]
    assert _writes_after_returning(out) == []
    assert plant.value("TIC-101.OP") == pytest.approx(op0)


async def test_short_outage_is_ridden_out_and_a_stop_file_aborts(tmp_path: Path) -> None:
    """12 s without the server is a gap, not an abort; the stop file then ends the test."""
    plant = open_loop_plant()
    async with rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml", run={"connection_lost_s": 30.0})
        op0, t = plant.value("TIC-101.OP"), plant.t_s + FAULT_AFTER_S
        r.at(t, r.server.network_down)
        r.at(t + 12.0, r.server.network_up)

        async def stop_file() -> None:
            (run_dir,) = await asyncio.to_thread(lambda: list(tmp_path.iterdir()))
            await asyncio.to_thread((run_dir / "STOP").touch)

        r.at(t + 600.0, stop_file)
        out = await _run(r, plan, tmp_path)
    assert out.abort is not None
    assert out.abort.cause is AbortCause.OPERATOR_ABORT
    assert "stop file" in out.abort.message
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
    df = Recorder.read(out.run_dir.data)
    gaps = df["TIC-101.PV.status"].str.startswith("Gap")
    assert 1 <= gaps.sum() <= 3
    assert (df["TIC-101.PV.status"][int(np.argmax(gaps.to_numpy())) + 3 :] == "Good").all()


async def test_operator_abort_returns_the_mv(tmp_path: Path) -> None:
    """The stop event (Ctrl-C, SIGTERM, the API) ends the test through the return."""
    plant = open_loop_plant()
    stop = asyncio.Event()
    async with rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        op0, t = plant.value("TIC-101.OP"), plant.t_s + FAULT_AFTER_S

        async def press() -> None:
            stop.set()

        r.at(t, press)
        out = await _run(r, plan, tmp_path, stop=stop)
    assert out.abort is not None
    assert out.abort.cause is AbortCause.OPERATOR_ABORT
    assert out.state is RunState.ABORTED
    assert plant.value("TIC-101.OP") == pytest.approx(op0)


async def test_internal_error_fails_the_run_after_returning_the_mv(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A bug in a task (here the recorder) still ends with the OP back, then surfaces."""
    plant = open_loop_plant()
    async with rig(plant) as r:
        plan = r.plan("heater_tic101_open_loop.yaml")
        op0, t = plant.value("TIC-101.OP"), plant.t_s + FAULT_AFTER_S

        def broken(*_args: object) -> None:
            raise RuntimeError("disk on fire")

        async def break_recorder() -> None:
            monkeypatch.setattr(Recorder, "record", broken)

        r.at(t, break_recorder)
        with pytest.raises(RuntimeError, match="disk on fire"):
            await _run(r, plan, tmp_path)
    (run_dir,) = await asyncio.to_thread(lambda: list(tmp_path.iterdir()))
    states = [x for x in Journal.read(run_dir / "journal.jsonl") if x["event"] == "state"]
    assert states[-1]["state"] == "FAILED"
    assert "disk on fire" in states[-1]["reason"]
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
