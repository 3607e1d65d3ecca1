"""Property: random interleavings of two agents and an operator on one plant never end
with the MV away from its true initial value — unless the operator acted last, and then
it is where the operator left it.

Each agent takes its leases, starts, moves and returns through its own guard and journal
against one plant, whose every write may lose its reply (after or before the DCS applied
it) or never be sent — or be held in the network (not applied, its reply lost, the agent
reconnecting on a new session) and delivered later, while its old session lives (five
ticks of the monotonic clock, one tick an action). An agent whose return could not finish
in its bound is recovered from its own journal, as ``stepagent recover`` would. Without
the leases the second agent took the first one's test value for its initial and the OP
was left displaced; without the account of writes that may still land, a held write
delivered after the return left it displaced too.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.dcs.client import SessionInfo
from agent.dcs.loops import ModeCheck
from agent.errors import LeaseError, StepAgentError, TransportError, WriteUnconfirmedError
from agent.plan import Plan
from agent.run import Guard, Journal, LeaseTable, ReturnStatus
from agent.run.kernel.returning import return_mvs
from agent.run.recovery import journal_facts
from agent.run.runner import lease_keys

from ..fakes import FakeClock, mode_check, one_mv_plan

V0 = 50.0  # the OP's true initial value, %
FAULTS = ("ok", "lost_applied", "lost_unapplied", "not_sent", "held")
SESSION_S = 5.0  # the session timeout the server grants, ticks


@dataclass
class Plant:
    """One loop: its OP and mode, and the faults its writes meet, in turn."""

    value: float = V0
    mode: int = 0
    faults: itertools.cycle[str] = field(default_factory=lambda: itertools.cycle(["ok"]))
    tick: float = 0.0  # the monotonic clock every agent reads
    network: list[tuple[float, float]] = field(default_factory=list)  # held: (sent, value)

    def deliver(self) -> None:
        """The held writes land, each if its session still lives (else the server,
        having closed it, refuses it), in a DCS that takes it (MAN)."""
        for sent, value in self.network:
            if self.tick - sent <= SESSION_S and self.mode == 0:
                self.value = value
        self.network.clear()


class Dcs:
    """One agent's view of the plant (a gateway), faults included unless ``reliable``."""

    def __init__(self, plant: Plant, reliable: bool = False) -> None:
        self.plant, self.reliable = plant, reliable
        self.epoch = 1

    def session(self) -> SessionInfo:
        return SessionInfo(self.epoch, SESSION_S)

    async def current(self, node: str) -> float:
        return self.plant.value

    async def mode(self, loop: str, want: str) -> ModeCheck:
        return mode_check(loop, want, self.plant.mode)

    async def precision(self, node: str, value: float) -> float:
        return 1e-9 * max(abs(value), 1.0)

    async def held(self, node: str, value: float) -> float:
        return value  # a floating-point node: holds the value asked

    async def write(self, node: str, value: float) -> float:
        fault = "ok" if self.reliable else next(self.plant.faults)
        if fault == "not_sent":
            raise TransportError("not connected")
        if fault == "held":  # in the network; the agent gives the session up
            self.plant.network.append((self.plant.tick, value))
            self.epoch += 1
            raise WriteUnconfirmedError(node, value, math.nan, "no reply; reconnected")
        if fault != "lost_unapplied" and self.plant.mode == 0:
            self.plant.value = value
        if fault in ("lost_applied", "lost_unapplied"):
            raise WriteUnconfirmedError(node, value, math.nan, "the reply was lost")
        return self.plant.value


@dataclass
class Agent:
    """One agent process: its journal, guard and leases."""

    name: str
    plan: Plan
    journal_path: Path
    leases: LeaseTable
    plant: Plant
    guard: Guard | None = None
    held: ExitStack = field(default_factory=ExitStack)

    async def start(self) -> None:
        if self.guard is not None:
            return
        try:
            self.held.enter_context(self.leases.hold(lease_keys(self.plan), self.name))
        except LeaseError:
            return  # refused: the other agent holds the MV
        guard = Guard(self.plan, Dcs(self.plant), Journal(self.journal_path), monotonic=self._tick)
        try:
            await guard.start()
        except StepAgentError:
            self.held.close()
            return
        self.guard = guard

    def _tick(self) -> float:
        return self.plant.tick

    async def _pause(self, seconds: float) -> None:
        """The watch's wait: time passes, and the network may deliver meanwhile."""
        self.plant.tick += max(seconds, 1.0)
        self.plant.deliver()

    async def move(self, value: float) -> None:
        if self.guard is not None:
            # Refused, taken over, in flight or not sent: the run's monitor's business.
            with contextlib.suppress(StepAgentError):
                await self.guard.write("TIC-101.OP", value)

    async def finish(self) -> None:
        """The return (bounded), then — if it could not finish — a recovery from the
        journal once the DCS answers reliably again; then the leases go."""
        if self.guard is None:
            return
        start = self.plant.tick

        def wall() -> float:  # a tick each look, the plant's clock with it
            self.plant.tick += 1.0
            return self.plant.tick - start

        out = await return_mvs(
            self.guard, FakeClock(), deadline_s=40, retry_s=1.0, wall=wall, pause=self._pause
        )
        if any(o.status is ReturnStatus.PENDING for o in out):
            facts = journal_facts(Journal.read(self.journal_path))
            again = Guard(self.plan, Dcs(self.plant, reliable=True), Journal(self.journal_path))
            await again.resume(facts.initial, facts.last, facts.in_flight, armed=False)
            await return_mvs(again, FakeClock())
        self.guard = None
        self.held.close()


# Kinds weighted so that most sequences start both agents and move the OP between.
KINDS = ["start"] * 3 + ["move"] * 6 + ["finish"] * 2 + ["operator_value", "operator_mode"]
KINDS += ["deliver"]
actions = st.lists(
    st.tuples(st.sampled_from(KINDS), st.sampled_from([0, 1]), st.integers(-10, 10)),
    min_size=4,
    max_size=40,
)


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(acts=actions, faults=st.lists(st.sampled_from(FAULTS), min_size=1, max_size=12))
def test_two_agents_and_an_operator_never_leave_the_mv_displaced(
    tmp_path_factory: pytest.TempPathFactory,
    acts: list[tuple[str, int, int]],
    faults: list[str],
) -> None:
    """Whatever the interleaving and the faults, once both agents are done the OP is at
    its true initial value, or — if the operator acted (a value or the mode) — where it
    was right after the operator's last action."""
    tmp = tmp_path_factory.mktemp("interleave")
    plant = Plant(faults=itertools.cycle(faults))
    plan = one_mv_plan(30.0, 70.0, 10.0)
    leases = LeaseTable(tmp / "leases")
    agents = [Agent(n, plan, tmp / f"{n}.jsonl", leases, plant) for n in ("A", "B")]
    after_operator: float | None = None

    async def play() -> None:
        nonlocal after_operator
        for kind, who, x in acts:
            agent = agents[who]
            plant.tick += 1.0
            if kind.startswith("operator") and plant.network:
                continue  # an agent's write landing late on the operator's value: not here
            if kind == "deliver":
                plant.deliver()
            elif kind == "start":
                await agent.start()
            elif kind == "finish":
                await agent.finish()
            elif kind == "move" and agent.guard is not None:
                await agent.move(agent.guard.last["TIC-101.OP"] + x)
            elif kind == "operator_value":
                plant.value = V0 + 2 * x + 0.5  # never a value an agent writes (whole %)
                after_operator = plant.value
            elif kind == "operator_mode" and x % 2 != plant.mode:
                plant.mode = x % 2  # AUTO (1) or back to MAN (0)
                after_operator = plant.value
        for agent in agents:
            await agent.finish()

    asyncio.run(play())
    expected = V0 if after_operator is None else after_operator
    assert plant.value == pytest.approx(expected, abs=1e-9)
