"""Crash recovery: a run that died (crash, kill, power loss) is found from its journal and
the same return-to-initial rule applied.

From the journal: each MV's value before the test (``initial``) and the last value the
agent set — the read-back of its last ``written`` record, or, when the last ``intent``
has no ``written`` (the agent died mid-write), either the value intended or the one it
replaced, whichever the DCS shows now. If the DCS shows neither, someone else moved the
MV (the operator, or the DCS watchdog putting it back): the agent does not write.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent.dcs.client import DcsClient
from agent.dcs.gateway import WriteGateway
from agent.errors import StepAgentError
from agent.logs import get_logger
from agent.run.clock import Clock
from agent.run.guard import Guard
from agent.run.journal import Journal
from agent.run.returning import ReturnOutcome, ReturnStatus, return_and_release
from agent.run.rundir import RunDir
from agent.run.shield import shielded
from agent.run.state import FINAL, RunState

__all__ = ["JournalFacts", "Recovered", "journal_facts", "recover", "recover_all"]

_log = get_logger(__name__)


@dataclass(frozen=True)
class JournalFacts:
    """What a journal says about the MVs of its run.

    Attributes
    ----------
    state
        The last state journalled.
    initial
        ``{node: value before the test}``.
    last
        ``{node: last value read back after an agent write}`` (initial when none).
    in_flight
        ``{node: (replaced, intended)}`` of an intent without its ``written``.
    """

    state: RunState | None
    initial: dict[str, float]
    last: dict[str, float]
    in_flight: dict[str, tuple[float, float]]


def journal_facts(records: list[dict[str, Any]]) -> JournalFacts:
    """Read the MVs' story out of a run's journal records."""
    state: RunState | None = None
    initial: dict[str, float] = {}
    last: dict[str, float] = {}
    in_flight: dict[str, tuple[float, float]] = {}
    for r in records:
        event = r.get("event")
        if event == "state":
            state = RunState(r["state"])
        elif event == "initial":
            initial[r["node"]] = float(r["value"])
            last.setdefault(r["node"], float(r["value"]))
        elif event == "intent":
            in_flight[r["node"]] = (float(r["replaces"]), float(r["value"]))
        elif event == "written":
            last[r["node"]] = float(r["read_back"])
            in_flight.pop(r["node"], None)
    return JournalFacts(state, initial, last, in_flight)


@dataclass(frozen=True)
class Recovered:
    """One unfinished run after recovery.

    Attributes
    ----------
    run_dir
        Its directory.
    died_in
        The state it was in when it died.
    returns
        What became of each MV.
    state
        The final state journalled now.
    """

    run_dir: RunDir
    died_in: RunState | None
    returns: tuple[ReturnOutcome, ...]
    state: RunState


async def recover(rd: RunDir, dcs: DcsClient, clock: Clock) -> Recovered:
    """Apply the return rule to one unfinished run and close its journal.

    Parameters
    ----------
    rd
        A run directory whose journal does not end in a final state.
    dcs
        A connected client of the run's server.
    clock
        The clock (steps of the ramp are one scan apart in it).

    Raises
    ------
    StepAgentError
        When the run already finished, its agent is still alive (it holds the run's
        lock), or its plan cannot be read.
    """
    with rd.hold():  # refuses a run whose agent is alive
        return await _recover(rd, dcs, clock)


async def _recover(rd: RunDir, dcs: DcsClient, clock: Clock) -> Recovered:
    facts = journal_facts(Journal.read(rd.journal))
    if facts.state in FINAL:
        raise StepAgentError(f"{rd.path}: the run finished ({facts.state}); nothing to recover")
    plan = rd.plan()
    journal = Journal(rd.journal)
    try:
        journal.append(
            {"event": "recovery", "died_in": str(facts.state), "t": clock.now().isoformat()}
        )
        gw = WriteGateway(dcs)
        last = dict(facts.last)
        for node, (replaced, intended) in facts.in_flight.items():
            now = await gw.current(node)
            last[node] = (
                intended
                if math.isfinite(now) and abs(now - intended) < abs(now - replaced)
                else replaced
            )
        guard = Guard(plan, gw, journal, now=clock.now)
        guard.resume(facts.initial, last)
        try:
            returns = tuple(
                await shielded(
                    return_and_release(guard, clock, lost=dcs.lost.is_set),
                    plan.run.return_timeout_s,
                )
            )
        except TimeoutError:
            raise StepAgentError(
                f"{rd.path}: the return was not confirmed within "
                f"{plan.run.return_timeout_s:g} s; the run stays unfinished — check the "
                "MVs and recover again"
            ) from None
        failed = [r for r in returns if r.status is ReturnStatus.FAILED]
        final = RunState.FAILED if failed else RunState.ABORTED
        told = "; ".join(r.message for r in returns) or "no MV had been moved"
        reason = f"recovered after the agent died in {facts.state}: {told}"
        journal.append(
            {
                "event": "state",
                "state": final.value,
                "reason": reason,
                "returns": [
                    {"node": r.node, "status": r.status.value, "message": r.message}
                    for r in returns
                ],
                "t": clock.now().isoformat(),
            }
        )
        _log.warning("unfinished run recovered", run=str(rd.path), state=final.value, reason=reason)
        return Recovered(rd, facts.state, returns, final)
    finally:
        journal.close()


async def recover_all(runs_dir: Path, dcs: DcsClient, clock: Clock) -> list[Recovered]:
    """Recover every unfinished run under ``runs_dir`` whose plan names this server."""
    out = []
    for rd in RunDir.unfinished(runs_dir):
        if rd.plan().server.endpoint != dcs.endpoint:
            _log.warning("unfinished run of another server left alone", run=str(rd.path))
            continue
        out.append(await recover(rd, dcs, clock))
    return out
