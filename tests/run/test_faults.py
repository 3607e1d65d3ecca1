"""Fault injection: each way a test ends early, against the simulated heater in lockstep.

Every test ends with the MV back at its value before the test — or untouched when the
operator took over — and the data recorded up to the fault kept.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from agent.run import AbortCause, Journal, ReturnStatus, RunState
from agent.run.record.events import InitialEvent, StateEvent
from agent.run.record.recorder import Recorder
from agent.sim import Mode, Plant

from .faulting import Action, now, run_with_faults
from .harness import Rig, run_dirs

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


async def test_cv_past_its_limit_aborts_and_returns_the_mv(tmp_path: Path) -> None:
    """A feed-flow step drives TIC-101.PV below 320 °C: abort, OP back to its start."""
    f = await run_with_faults(
        tmp_path, lambda r: [(0.0, now(lambda: r.plant.inject_disturbance("feed_flow", 80.0)))]
    )
    assert f.out.state is RunState.ABORTED
    assert f.cause is AbortCause.CV_LIMIT
    assert f.out.abort is not None
    assert f.out.abort.tag == "TIC-101.PV"
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.plant.value("TIC-101.OP") == pytest.approx(f.op0)
    assert f.data()["TIC-101.PV"].min() < 320.0  # the breach itself is in the data


async def test_operator_mode_change_ends_the_test_without_a_write(tmp_path: Path) -> None:
    """TIC-101 put in AUTO by the operator: abort, and the agent writes nothing more."""
    f = await run_with_faults(
        tmp_path, lambda r: [(0.0, now(lambda: r.plant.set_mode_as_operator("TIC-101", Mode.AUTO)))]
    )
    assert f.out.state is RunState.ABORTED
    assert f.cause is AbortCause.MODE_CHANGED
    assert [x.status for x in f.out.returns] == [ReturnStatus.OPERATOR]
    assert "operator" in f.out.returns[0].message
    assert f.writes_after_returning() == []
    assert f.plant.value("TIC-101.MODE") == Mode.AUTO


async def test_operator_writing_the_mv_wins(tmp_path: Path) -> None:
    """The operator sets TIC-101.OP to 57 %: abort, the agent leaves it at 57 %."""

    def faults(r: Rig) -> list[tuple[float, Action]]:
        async def operator() -> None:
            await r.server.operator_write("TIC-101.OP", 57.0)

        return [(0.0, operator)]

    f = await run_with_faults(tmp_path, faults)
    assert f.out.state is RunState.ABORTED
    assert f.cause is AbortCause.MV_CHANGED
    assert [x.status for x in f.out.returns] == [ReturnStatus.OPERATOR]
    assert f.writes_after_returning() == []
    assert f.plant.value("TIC-101.OP") == 57.0


async def test_bad_quality_for_too_many_scans_aborts(tmp_path: Path) -> None:
    """TIC-101.PV goes Bad: after the plan's number of scans, abort and return the OP."""
    f = await run_with_faults(
        tmp_path,
        lambda r: [(0.0, now(lambda: r.plant.set_bad("TIC-101.PV", True)))],
        run={"bad_scans": 3},
    )
    assert f.cause is AbortCause.BAD_QUALITY
    assert f.out.state is RunState.ABORTED
    assert f.plant.value("TIC-101.OP") == pytest.approx(f.op0)
    # Three bad scans are tolerated, the fourth ends the test.
    assert (f.data()["TIC-101.PV.status"] == "BadSensorFailure").sum() == 4


async def test_frozen_cv_aborts(tmp_path: Path) -> None:
    """TIC-101.PV stops changing: after frozen_s, abort and return the OP."""
    f = await run_with_faults(
        tmp_path,
        lambda r: [(0.0, now(lambda: r.plant.freeze("TIC-101.PV", True)))],
        run={"frozen_s": 300.0},
    )
    assert f.cause is AbortCause.FROZEN
    assert f.plant.value("TIC-101.OP") == pytest.approx(f.op0)
    assert f.t + 300.0 <= f.last_row_s() <= f.t + 300.0 + 2 * 6.0


async def test_server_outage_longer_than_allowed_aborts_reconnects_and_returns(
    tmp_path: Path,
) -> None:
    """The server stops for 40 s (30 s allowed): abort, reconnect when it is back, return
    (before the DCS watchdog's 60 s)."""
    f = await run_with_faults(
        tmp_path,
        lambda r: [(0.0, r.server.network_down), (40.0, r.server.network_up)],
        run={"connection_lost_s": 30.0},
    )
    assert f.cause is AbortCause.CONNECTION_LOST
    assert f.out.state is RunState.ABORTED
    assert [x.status for x in f.out.returns] == [ReturnStatus.RETURNED]
    assert f.plant.value("TIC-101.OP") == pytest.approx(f.op0)
    assert f.data()["TIC-101.PV.status"].str.startswith("Gap").sum() >= 5


async def test_outage_past_the_dcs_watchdog_leaves_the_return_to_the_dcs(
    tmp_path: Path,
) -> None:
    """Down for 3 min: the DCS watchdog (60 s) puts the loop back; the agent sees it and
    writes nothing."""
    f = await run_with_faults(
        tmp_path,
        lambda r: [(0.0, r.server.network_down), (180.0, r.server.network_up)],
        run={"connection_lost_s": 30.0},
    )
    assert f.cause is AbortCause.CONNECTION_LOST
    assert [x.status for x in f.out.returns] == [ReturnStatus.ALREADY_BACK]
    assert f.writes_after_returning() == []
    assert f.plant.value("TIC-101.OP") == pytest.approx(f.op0)


async def test_short_outage_is_ridden_out_and_a_stop_file_aborts(tmp_path: Path) -> None:
    """12 s without the server is a gap, not an abort; the stop file then ends the test."""

    async def stop_file() -> None:
        (run_dir,) = await asyncio.to_thread(run_dirs, tmp_path)
        await asyncio.to_thread((run_dir / "STOP").touch)

    f = await run_with_faults(
        tmp_path,
        lambda r: [
            (0.0, r.server.network_down),
            (12.0, r.server.network_up),
            (600.0, stop_file),
        ],
        run={"connection_lost_s": 30.0},
    )
    assert f.cause is AbortCause.OPERATOR_ABORT
    assert f.out.abort is not None
    assert "stop file" in f.out.abort.message
    assert f.plant.value("TIC-101.OP") == pytest.approx(f.op0)
    status = f.data()["TIC-101.PV.status"]
    gaps = status.str.startswith("Gap")
    assert 1 <= gaps.sum() <= 3
    assert (status[int(np.argmax(gaps.to_numpy())) + 3 :] == "Good").all()


async def test_operator_abort_returns_the_mv(tmp_path: Path) -> None:
    """The stop event (Ctrl-C, SIGTERM, the API) ends the test through the return."""
    stop = asyncio.Event()
    f = await run_with_faults(tmp_path, lambda r: [(0.0, now(stop.set))], stop=stop)
    assert f.cause is AbortCause.OPERATOR_ABORT
    assert f.out.state is RunState.ABORTED
    assert f.plant.value("TIC-101.OP") == pytest.approx(f.op0)


async def test_internal_error_fails_the_run_after_returning_the_mv(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A bug in a task (here the recorder) still ends with the OP back, then surfaces."""

    def broken(*_args: object, **_kwargs: object) -> None:
        raise RuntimeError("disk on fire")

    plants: list[Plant] = []

    def faults(r: Rig) -> list[tuple[float, Action]]:
        plants.append(r.plant)
        return [(0.0, now(lambda: monkeypatch.setattr(Recorder, "record", broken)))]

    with pytest.raises(RuntimeError, match="disk on fire"):
        await run_with_faults(tmp_path, faults)
    (run_dir,) = await asyncio.to_thread(run_dirs, tmp_path)
    states = [x for x in Journal.read(run_dir / "journal.jsonl") if isinstance(x, StateEvent)]
    assert states[-1].state is RunState.FAILED
    assert "disk on fire" in states[-1].reason
    returned = states[-1].extra["returns"][0]
    assert returned["status"] == "returned"
    assert plants[0].value("TIC-101.OP") == pytest.approx(returned_initial(run_dir))


def returned_initial(run_dir: Path) -> float:
    """TIC-101.OP's value before the test, from the journal."""
    initial = [
        x.value for x in Journal.read(run_dir / "journal.jsonl") if isinstance(x, InitialEvent)
    ]
    return initial[0]
