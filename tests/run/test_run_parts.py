"""The run's pure parts: monitor, state machine, journal facts, moves, the way back."""

from __future__ import annotations

import asyncio
from datetime import datetime, timedelta
from pathlib import Path

import pytest

from agent.dcs.client import Reading
from agent.errors import StepAgentError, WriteRejectedError
from agent.plan import Plan
from agent.run import AbortCause, Guard, Journal, Monitor, ReturnStatus, RunDir, RunState
from agent.run.kernel.returning import return_and_release, return_mvs
from agent.run.kernel.state import StateMachine
from agent.run.record.events import Event, InitialEvent, IntentEvent, StateEvent, WrittenEvent
from agent.run.record.shield import shielded, timed_out
from agent.run.recovery import journal_facts
from agent.run.runner import Move, planned_moves
from agent.signals.schedule import Schedule

from .fakes import T0, FakeClock, FakeGateway, one_mv_plan, steps_plan


def _plan(**run: float | bool) -> Plan:
    return steps_plan(run=dict(run))


def _good(v: float) -> Reading:
    return Reading(v, "Good", True, T0)


BAD = Reading(float("nan"), "BadSensorFailure", False, T0)


def _scan(
    pv: float = 350.0, op: float = 50.0, mode: float = 0.0, more: dict[str, Reading] | None = None
) -> dict[str, Reading]:
    base = {
        "TIC-101.PV": _good(pv),
        "TIC-101.OP": _good(op),
        "TIC-101.MODE": _good(mode),
        "FIC-101.MODE": _good(2.0),
    }
    return base | (more or {})


def _t(k: int) -> datetime:
    return T0 + timedelta(seconds=6 * k)


def _monitor(plan: Plan | None = None) -> Monitor:
    return Monitor(plan or _plan(), lambda node, value: value == 50.0)


def test_monitor_passes_a_healthy_scan() -> None:
    """Everything in limits, in mode and at the agent's value: carry on."""
    assert _monitor().scan(_t(0), _scan()) is None


@pytest.mark.parametrize(
    ("scan", "cause"),
    [
        (_scan(pv=380.5), AbortCause.CV_LIMIT),
        (_scan(pv=319.0), AbortCause.CV_LIMIT),
        (_scan(mode=1.0), AbortCause.MODE_CHANGED),
        (_scan(more={"FIC-101.MODE": _good(1.0)}), AbortCause.MODE_CHANGED),
        (_scan(op=57.0), AbortCause.MV_CHANGED),
    ],
)
def test_monitor_aborts_on_each_cause(scan: dict[str, Reading], cause: AbortCause) -> None:
    """A CV past a limit, a mode changed, an MV moved by someone else: abort, with why."""
    verdict = _monitor().scan(_t(0), scan)
    assert verdict is not None
    assert verdict.cause is cause


def test_bad_quality_is_tolerated_for_the_plans_number_of_scans() -> None:
    """Three bad scans pass, the fourth aborts; a good scan in between starts again."""
    m = _monitor(_plan(bad_scans=3))
    assert [m.scan(_t(k), _scan(more={"TIC-101.PV": BAD})) for k in range(3)] == [None] * 3
    assert m.scan(_t(3), _scan()) is None
    assert [m.scan(_t(4 + k), _scan(more={"TIC-101.PV": BAD})) for k in range(3)] == [None] * 3
    verdict = m.scan(_t(7), _scan(more={"TIC-101.PV": BAD}))
    assert verdict is not None
    assert verdict.cause is AbortCause.BAD_QUALITY
    assert "BadSensorFailure" in verdict.message


def test_a_mode_read_good_but_not_a_number_counts_as_bad_quality() -> None:
    """A mode node Good with no number (a reading made elsewhere than the client): not
    another mode, not ignored either — a bad scan, and enough of them end the test (left
    out, the writer retried its move for ever and nothing ended the test)."""
    m = _monitor(_plan(bad_scans=2))
    odd = {"TIC-101.MODE": Reading(float("nan"), "Good", True, _t(0))}
    assert [m.scan(_t(k), _scan(more=odd)) for k in range(2)] == [None] * 2
    verdict = m.scan(_t(2), _scan(more=odd))
    assert verdict is not None
    assert verdict.cause is AbortCause.BAD_QUALITY


def test_a_cv_frozen_for_frozen_s_aborts() -> None:
    """The same PV value, exactly, for 300 s is a frozen instrument."""
    m = _monitor(_plan(frozen_s=300.0))
    verdicts = [m.scan(_t(k), _scan(pv=351.25)) for k in range(51)]
    assert verdicts[:50] == [None] * 50
    last = verdicts[50]
    assert last is not None
    assert last.cause is AbortCause.FROZEN


def test_a_lost_connection_aborts_only_after_connection_lost_s() -> None:
    """Lost for 30 s is allowed, longer is not; a good scan forgets the loss."""
    m = _monitor(_plan(connection_lost_s=30.0))
    assert [m.lost(_t(k), "down") for k in range(6)] == [None] * 6  # 0 .. 30 s
    assert m.scan(_t(6), _scan()) is None
    assert [m.lost(_t(7 + k), "down") for k in range(6)] == [None] * 6
    verdict = m.lost(_t(13), "down")
    assert verdict is not None
    assert verdict.cause is AbortCause.CONNECTION_LOST


def test_scan_reads_refused_abort_as_lost_ones_and_say_refused() -> None:
    """Reads the DCS refuses count as lost scans; the abort says they were refused."""
    m = _monitor(_plan(connection_lost_s=30.0))
    assert [m.lost(_t(k), "busy", refused=True) for k in range(6)] == [None] * 6
    verdict = m.lost(_t(6), "BadTooManyOperations", refused=True)
    assert verdict is not None
    assert verdict.cause is AbortCause.CONNECTION_LOST
    assert "refused the scan reads for 36 s (BadTooManyOperations)" in verdict.message


def test_state_machine_allows_only_the_drawn_transitions(tmp_path: Path) -> None:
    """The happy path is journalled in order; a jump from RUNNING to DONE is refused."""
    journal = Journal(tmp_path / "j.jsonl")
    sm = StateMachine(journal, lambda: T0)
    for state in (RunState.APPROVED, RunState.RUNNING, RunState.RETURNING):
        sm.to(state, "ok")
    with pytest.raises(StepAgentError, match="cannot go to DONE"):
        sm.to(RunState.DONE)
    sm.to(RunState.FITTING)
    sm.to(RunState.DONE)
    with pytest.raises(StepAgentError):
        sm.to(RunState.RUNNING)
    states = [r.state.value for r in Journal.read(journal.path) if isinstance(r, StateEvent)]
    assert states == ["PRECHECK", "APPROVED", "RUNNING", "RETURNING", "FITTING", "DONE"]


def test_journal_facts_find_an_unconfirmed_write() -> None:
    """An intent without its written record is in flight: both values are possible."""
    records: list[Event] = [
        StateEvent(RunState.RUNNING, "", T0),
        InitialEvent("TIC-101.OP", 50.0, T0),
        IntentEvent("TIC-101.OP", 54.0, 50.0, T0),
        WrittenEvent("TIC-101.OP", 54.0, 54.0, T0),
        IntentEvent("TIC-101.OP", 46.0, 54.0, T0),
    ]
    facts = journal_facts(records)
    assert facts.state is RunState.RUNNING
    assert facts.initial == {"TIC-101.OP": 50.0}
    assert facts.last == {"TIC-101.OP": 54.0}
    assert facts.in_flight == {"TIC-101.OP": (54.0, 46.0)}


def test_planned_moves_skip_writes_that_change_nothing() -> None:
    """A schedule starting at the current value does not write it again."""
    sch = Schedule("steps", 50.0, (0.0, 60.0, 120.0, 180.0), (50.0, 54.0, 54.0, 46.0), 240.0)
    assert planned_moves({"TIC-101.OP": sch}, {"TIC-101.OP": 50.0}) == [
        Move(60.0, "TIC-101.OP", 54.0),
        Move(180.0, "TIC-101.OP", 46.0),
    ]


async def _moved_guard(tmp_path: Path, to: float) -> tuple[Guard, FakeGateway]:
    gw = FakeGateway(50.0)
    guard = Guard(_plan(), gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    while guard.last["TIC-101.OP"] != to:
        step = max(-4.0, min(4.0, to - guard.last["TIC-101.OP"]))
        await guard.write("TIC-101.OP", guard.last["TIC-101.OP"] + step)
    gw.writes.clear()
    return guard, gw


@pytest.mark.asyncio
async def test_the_return_ramps_within_the_maximum_move(tmp_path: Path) -> None:
    """From 59 back to 50 with max_move 4: 55, 51, 50, one scan apart."""
    guard, gw = await _moved_guard(tmp_path, 59.0)
    clock = FakeClock()
    out = await return_mvs(guard, clock)
    assert [after for _, after, _ in gw.writes] == [55.0, 51.0, 50.0]
    assert clock.t - T0 == timedelta(seconds=12)
    assert [o.status for o in out] == [ReturnStatus.RETURNED]


@pytest.mark.asyncio
async def test_the_return_does_not_write_once_the_operator_moved_the_mv(tmp_path: Path) -> None:
    """The operator put 57: no write, and the outcome says the operator is in charge."""
    guard, gw = await _moved_guard(tmp_path, 58.0)
    gw.value = 57.0
    out = await return_mvs(guard, FakeClock())
    assert gw.writes == []
    assert out[0].status is ReturnStatus.OPERATOR


@pytest.mark.asyncio
async def test_the_return_sees_an_mv_already_put_back(tmp_path: Path) -> None:
    """The DCS watchdog put the MV back to its initial value: nothing to write."""
    guard, gw = await _moved_guard(tmp_path, 58.0)
    gw.value = 50.0
    out = await return_mvs(guard, FakeClock())
    assert gw.writes == []
    assert out[0].status is ReturnStatus.ALREADY_BACK


@pytest.mark.asyncio
async def test_shielded_cleanup_finishes_when_its_caller_is_cancelled() -> None:
    """Cancelling the caller does not cut the cleanup short; the cancel then goes on."""
    done = asyncio.Event()
    release = asyncio.Event()

    async def cleanup() -> str:
        await release.wait()
        done.set()
        return "back"

    async def caller() -> str:
        return await shielded(cleanup(), timeout_s=5.0)

    async with asyncio.timeout(5):
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(caller())
            await asyncio.sleep(0)
            task.cancel()
            await asyncio.sleep(0)
            assert not done.is_set()
            release.set()
        assert done.is_set()
        assert task.cancelled()


@pytest.mark.asyncio
async def test_a_cleanup_that_times_out_while_its_caller_is_cancelled_still_cancels() -> None:
    """Both at once: the caller gets CancelledError (the cancel is not swallowed by the
    timeout), with the TimeoutError as its cause so the caller can still journal it."""

    raised: list[BaseException] = []

    async def caller() -> None:
        try:
            await shielded(asyncio.Event().wait(), timeout_s=0.05)
        except BaseException as exc:
            raised.append(exc)
            raise

    async with asyncio.timeout(5):
        task = asyncio.ensure_future(caller())
        await asyncio.sleep(0)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
    assert isinstance(raised[0], asyncio.CancelledError)
    assert isinstance(raised[0].__cause__, TimeoutError)
    assert timed_out(raised[0])
    assert not timed_out(asyncio.CancelledError())


@pytest.mark.asyncio
async def test_shielded_cleanup_is_bounded_in_time() -> None:
    """A cleanup that hangs is stopped at its time bound with TimeoutError."""
    async with asyncio.timeout(5):
        with pytest.raises(TimeoutError):
            await shielded(asyncio.Event().wait(), timeout_s=0.01)


@pytest.mark.asyncio
async def test_without_ramping_the_steps_back_are_back_to_back(tmp_path: Path) -> None:
    """ramp_return false: still no step above max_move, but no scan between them."""
    gw = FakeGateway(50.0)
    plan = _plan(ramp_return=False)
    guard = Guard(plan, gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    for v in (54.0, 58.0):
        await guard.write("TIC-101.OP", v)
    clock = FakeClock()
    await return_mvs(guard, clock)
    assert [after for _, after, _ in gw.writes][2:] == [54.0, 50.0]
    assert clock.t == T0


def test_a_run_whose_agent_holds_its_lock_is_not_recovered(tmp_path: Path) -> None:
    """An unfinished journal of a live agent (lock held) is left alone; once the agent is
    gone (lock released) the run is found for recovery."""
    plan = _plan()
    rd = RunDir.create(tmp_path, plan, T0)
    journal = Journal(rd.journal)
    StateMachine(journal, lambda: T0).to(RunState.APPROVED)
    journal.close()
    with rd.hold():
        assert rd.alive()  # another descriptor cannot take it either
        assert RunDir.unfinished(tmp_path) == []
        with pytest.raises(StepAgentError, match="another agent"), rd.hold():
            pass
    assert RunDir.unfinished(tmp_path) == [rd]
    assert not rd.alive()


class _RefusingReturn(FakeGateway):
    """The DCS refuses every write to the MV after ``allowed`` of them (heartbeats pass)."""

    def __init__(self, value: float, allowed: int) -> None:
        super().__init__(value)
        self.allowed = allowed

    async def write(self, node: str, value: float) -> float:
        if node != "WATCHDOG.COUNT" and self.allowed == 0:
            raise WriteRejectedError(node, "BadNotWritable", f"write {value:g}")
        self.allowed -= node != "WATCHDOG.COUNT"
        return await super().write(node, value)


@pytest.mark.asyncio
@pytest.mark.parametrize(("refuse", "disarmed"), [(True, False), (False, True)])
async def test_the_watchdog_stays_armed_when_an_mv_could_not_be_returned(
    tmp_path: Path, refuse: bool, disarmed: bool
) -> None:
    """A return the plant refuses leaves the DCS watchdog armed (its way back still
    stands); a completed return disarms it (count 0)."""
    plan = one_mv_plan(
        40.0, 60.0, 10.0, run={"heartbeat": {"node": "WATCHDOG.COUNT", "interval_s": 10.0}}
    )
    gw = _RefusingReturn(50.0, allowed=1 if refuse else 99)
    guard = Guard(plan, gw, Journal(tmp_path / "j.jsonl"))
    await guard.start()
    await guard.heartbeat(1)
    await guard.write("TIC-101.OP", 54.0)
    out = await return_and_release(guard, FakeClock())
    assert (out.outcomes[0].status is ReturnStatus.FAILED) is refuse
    assert (0.0 in gw.heartbeats) is disarmed
