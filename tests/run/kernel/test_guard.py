"""The guard against a fake gateway: no write ever leaves the envelope."""

from __future__ import annotations

import asyncio
import math
from datetime import timedelta
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.errors import ApprovalError, GuardRefusedError, OperatorTookOverError, SignalDesignError
from agent.plan import Plan
from agent.run import Guard, Journal, ReturnOutcome
from agent.run.kernel.returning import return_mvs
from agent.run.record.events import IntentEvent
from agent.run.runner import planned_moves
from agent.signals.plan_design import design_plan

from ..fakes import T0, FakeClock, FakeGateway, one_mv_plan


def plan(low: float, high: float, max_move: float) -> Plan:
    return one_mv_plan(low, high, max_move)


actions = st.lists(
    st.one_of(
        st.tuples(st.just("write"), st.floats(-50.0, 150.0) | st.just(math.nan)),
        st.tuples(st.just("operator-value"), st.floats(0.0, 100.0)),
        st.tuples(st.just("operator-mode"), st.sampled_from([0, 1, 2])),
    ),
    max_size=30,
)


@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    low=st.floats(0.0, 60.0),
    span=st.floats(1.0, 40.0),
    move=st.floats(0.1, 20.0),
    start=st.floats(0.0, 1.0),
    acts=actions,
)
def test_no_write_ever_leaves_the_envelope(
    tmp_path_factory: pytest.TempPathFactory,
    low: float,
    span: float,
    move: float,
    start: float,
    acts: list[tuple[str, float]],
) -> None:
    """Random plans, requests and operator interference: every write that reaches the
    DCS is inside the limits, within the maximum move, with the loop in MAN, and none
    follows an operator's change the guard could see (the run's monitor sees the rest)."""
    p = plan(low, low + span, move)
    gw = FakeGateway(low + start * span, 0)
    journal = Journal(tmp_path_factory.mktemp("j") / "journal.jsonl")
    guard = Guard(p, gw, journal)

    async def run() -> None:
        await guard.start()
        agent_value = gw.value
        taken = False  # what the guard can see at a write: another value or mode
        for kind, x in acts:
            if kind == "write":
                moved = abs(gw.value - agent_value) > 1e-6 * max(span, 1.0)  # guard's tolerance
                # The guard reads mode and value only for a request that passes its own
                # checks (limits, maximum move); a refused request sees nothing.
                plausible = (
                    math.isfinite(x)
                    and low <= x <= low + span
                    and abs(x - agent_value) <= move * (1 + 1e-9)
                )
                taken = taken or (plausible and (gw.mode_number != 0 or moved))
                before = len(gw.writes)
                try:
                    await guard.write("TIC-101.OP", x)
                    agent_value = gw.value
                except OperatorTookOverError:
                    assert taken
                except GuardRefusedError:
                    pass
                if taken:
                    assert len(gw.writes) == before  # never a write once taken over
            elif kind == "operator-value":
                gw.value = x
            else:
                gw.mode_number = int(x)

    asyncio.run(run())
    journal.close()
    for before, after, mode in gw.writes:
        assert math.isfinite(after)
        assert low - 1e-9 <= after <= low + span + 1e-9
        assert abs(after - before) <= move * (1 + 1e-9) + 1e-12
        assert mode == 0


def test_each_write_is_journalled_before_it_is_sent(tmp_path: Path) -> None:
    """The intent (with the value replaced) is on disk before the gateway is called."""
    p = plan(40.0, 60.0, 10.0)
    path = tmp_path / "journal.jsonl"
    journal = Journal(path)

    class Checking(FakeGateway):
        async def write(self, node: str, value: float) -> float:
            last = Journal.read(path)[-1]
            assert isinstance(last, IntentEvent)
            assert (last.node, last.value, last.replaces) == (node, value, self.value)
            return await super().write(node, value)

    gw = Checking(50.0, 0)
    guard = Guard(p, gw, journal)

    async def run() -> None:
        await guard.start()
        await guard.write("TIC-101.OP", 55.0)
        await guard.write("TIC-101.OP", 50.0, returning=True)

    asyncio.run(run())
    events = [e.kind for e in Journal.read(path)]
    assert events == ["state", "initial", "intent", "written", "intent", "written"][1:]
    assert guard.initial == {"TIC-101.OP": 50.0}


@pytest.mark.parametrize(
    ("node", "value", "match"),
    [
        ("FIC-101.OP", 50.0, "not an MV of the plan"),
        ("TIC-101.OP", 61.0, "outside the approved"),
        ("TIC-101.OP", 39.0, "outside the approved"),
        ("TIC-101.OP", float("nan"), "not a number"),
    ],
)
def test_refusals_say_why(tmp_path: Path, node: str, value: float, match: str) -> None:
    """Off the allow-list, outside the limits, not a number: refused, nothing sent."""
    gw = FakeGateway(50.0, 0)
    guard = Guard(plan(40.0, 60.0, 30.0), gw, Journal(tmp_path / "j.jsonl"))

    async def run() -> None:
        await guard.start()
        await guard.write(node, value)

    with pytest.raises(GuardRefusedError, match=match):
        asyncio.run(run())
    assert gw.writes == []


def test_returning_goes_only_towards_the_initial_value(tmp_path: Path) -> None:
    """A return write must lie between the last value and the one before the test."""
    gw = FakeGateway(50.0, 0)
    guard = Guard(plan(40.0, 60.0, 10.0), gw, Journal(tmp_path / "j.jsonl"))

    async def run() -> None:
        await guard.start()
        await guard.write("TIC-101.OP", 58.0)
        with pytest.raises(GuardRefusedError, match="not on the way back"):
            await guard.write("TIC-101.OP", 59.0, returning=True)
        await guard.write("TIC-101.OP", 50.0, returning=True)

    asyncio.run(run())
    assert gw.value == 50.0


def test_after_the_approval_expires_only_the_way_back_is_written(tmp_path: Path) -> None:
    """At the instant the approval expires a move of the signal is refused (nothing
    journalled, nothing sent), and the way back still goes through: expiry ends the
    test, it never leaves the MV where the test put it."""
    clock = FakeClock()
    gw = FakeGateway(50.0, 0)
    path = tmp_path / "j.jsonl"
    until = T0 + timedelta(hours=1)
    guard = Guard(plan(40.0, 60.0, 10.0), gw, Journal(path), now=clock.now, approved_until=until)

    async def run() -> None:
        await guard.start()
        await guard.write("TIC-101.OP", 55.0)
        clock.t = until
        with pytest.raises(ApprovalError, match="approval expired at 2026-01-05T07:00:00"):
            await guard.write("TIC-101.OP", 58.0)
        assert [e.kind for e in Journal.read(path)] == ["initial", "intent", "written"]
        await guard.write("TIC-101.OP", 50.0, returning=True)

    asyncio.run(run())
    assert [after for _, after, _ in gw.writes] == [55.0, 50.0]


def test_bad_quality_refuses_without_taking_over(tmp_path: Path) -> None:
    """A NaN read refuses this write but a later good read lets the next through."""
    gw = FakeGateway(50.0, 0)
    guard = Guard(plan(40.0, 60.0, 10.0), gw, Journal(tmp_path / "j.jsonl"))

    async def run() -> None:
        await guard.start()
        gw.value = math.nan
        with pytest.raises(GuardRefusedError, match="no good value"):
            await guard.write("TIC-101.OP", 55.0)
        gw.value = 50.0
        await guard.write("TIC-101.OP", 55.0)

    asyncio.run(run())
    assert guard.taken_over == set()


def test_writes_before_start_are_refused(tmp_path: Path) -> None:
    """Without the initial values there is nothing to return to: no write."""
    guard = Guard(plan(40.0, 60.0, 10.0), FakeGateway(50.0, 0), Journal(tmp_path / "j.jsonl"))
    with pytest.raises(GuardRefusedError, match="not started"):
        asyncio.run(guard.write("TIC-101.OP", 55.0))


kinds = st.sampled_from(["prbs", "gbn", "steps"])


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    low=st.floats(0.0, 60.0),
    span=st.floats(4.0, 40.0),
    move_fraction=st.floats(0.3, 1.0),
    amp_fraction=st.floats(0.05, 0.25),
    start=st.floats(0.1, 0.9),
    kind=kinds,
    seed=st.integers(0, 10_000),
    interfere_at=st.integers(0, 400),
    interference=st.sampled_from(["none", "value", "mode"]),
    stop_at=st.integers(1, 400),
)
def test_designed_schedules_and_the_return_never_leave_the_envelope(
    tmp_path_factory: pytest.TempPathFactory,
    low: float,
    span: float,
    move_fraction: float,
    amp_fraction: float,
    start: float,
    kind: str,
    seed: int,
    interfere_at: int,
    interference: str,
    stop_at: int,
) -> None:
    """A designed schedule written move by move, cut short at a random move and walked
    back with the run's return: every write is inside the limits (or on the way back to
    the start), within the maximum move, in MAN, and none after the operator's change."""
    high = low + span
    amplitude = amp_fraction * span
    max_move = max(2.0 * amplitude, move_fraction * span / 2)
    p = one_mv_plan(
        low,
        high,
        max_move,
        signal={"kind": kind, "amplitude": amplitude, "seed": seed},
        min_hold_s=60.0,
        prior={"gain": 1.0, "deadtime_s": 60.0, "lag_s": 120.0},
        max_duration_s=7200.0,
    )
    initial = low + start * span
    try:
        (design,) = design_plan(p, {"TIC-101.OP": initial})
    except SignalDesignError:
        return  # a signal that cannot fit is refused at design; nothing is written
    gw = FakeGateway(initial, 0)
    journal = Journal(tmp_path_factory.mktemp("j") / "journal.jsonl")
    guard = Guard(p, gw, journal)
    moves = planned_moves({"TIC-101.OP": design.schedule}, {"TIC-101.OP": initial})

    async def run() -> list[ReturnOutcome]:
        await guard.start()
        for k, move in enumerate(moves[:stop_at]):
            if k == interfere_at and interference == "value":
                gw.value = min(high, gw.value + max_move / 3)
            if k == interfere_at and interference == "mode":
                gw.mode_number = 1
            try:
                await guard.write(move.node, move.value)
            except OperatorTookOverError:
                break
        return await return_mvs(guard, FakeClock())

    n_before = len(gw.writes)
    outcome = asyncio.run(run())
    journal.close()
    took_over = interference != "none" and interfere_at < min(stop_at, len(moves))
    for before, after, mode in gw.writes[n_before:]:
        assert math.isfinite(after)
        on_way_back = min(before, initial) - 1e-9 <= after <= max(before, initial) + 1e-9
        assert low - 1e-9 <= after <= high + 1e-9 or on_way_back
        assert abs(after - before) <= max_move * (1 + 1e-9) + 1e-12
        assert mode == 0
    if took_over:
        assert outcome[0].status.value in ("operator", "already_back")
    else:
        assert gw.value == pytest.approx(initial)


def test_the_data_say_unknown_while_a_write_is_in_flight(tmp_path: Path) -> None:
    """From the instant a write is sent until its outcome is known, the MV's value in
    force is unknown (a row written meanwhile — a slow write — shows no value, not the
    old one); confirmed, it is the value read back from that instant; a write answered
    with no reply stays unknown."""
    from datetime import timedelta

    from agent.errors import WriteUnconfirmedError

    p = plan(40.0, 60.0, 10.0)
    clock = FakeClock()
    seen: list[float] = []

    class Slow(FakeGateway):
        async def write(self, node: str, value: float) -> float:
            seen.append(guard.trace.at(node, clock.t + timedelta(seconds=1)))
            if value == 57.0:
                raise WriteUnconfirmedError(node, value, math.nan, "sent, no reply")
            return await super().write(node, value)

    guard = Guard(p, Slow(50.0, 0), Journal(tmp_path / "j.jsonl"), now=clock.now)

    async def run() -> None:
        await guard.start()
        clock.t += timedelta(seconds=6)
        await guard.write("TIC-101.OP", 55.0)
        clock.t += timedelta(seconds=6)
        with pytest.raises(WriteUnconfirmedError):
            await guard.write("TIC-101.OP", 57.0)

    asyncio.run(run())
    assert all(math.isnan(v) for v in seen)  # while each write was under way
    t0 = clock.t - timedelta(seconds=12)
    assert guard.trace.at("TIC-101.OP", t0 + timedelta(seconds=1)) == 50.0
    assert guard.trace.at("TIC-101.OP", t0 + timedelta(seconds=7)) == 55.0
    assert math.isnan(guard.trace.at("TIC-101.OP", t0 + timedelta(seconds=13)))
