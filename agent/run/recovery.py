"""Crash recovery: a run that died (crash, kill, power loss) or whose return could not
finish is found from its journal, and the same return-to-initial rule applied.

From the journal: each MV's value before the test (``initial``), the last value the
agent confirmed, and any write in flight (an ``intent`` without its ``written``, or an
``unconfirmed`` one) — which counts as every value it may have left. If the DCS shows
none of the agent's values, someone else moved the MV (the operator, or the DCS
watchdog putting it back): the agent does not write.

Recovery stays inside the approval. It acts only on a run directory this agent created
under a genuine approval (the signature verifies with this agent's key, for exactly the
plan in the directory; an approval that counts its runs needs the run's signed record of
one, ``spend.json``, within them); it refuses an initial value outside the plan's MV limits or the
tag's instrument range; it holds the run's leases while it works; it watches the CVs on
the way back and stops walking when one crosses a limit; and it disarms the DCS watchdog
only when the journal shows this run armed it. A directory it cannot trust or read is set
aside with one line saying why, and never stops the recovery of the others.
"""

from __future__ import annotations

import asyncio
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from agent.dcs.client import DcsClient
from agent.errors import (
    ConfigError,
    DcsError,
    GuardRefusedError,
    LeaseError,
    RecordError,
    StepAgentError,
)
from agent.logs import get_logger
from agent.plan import Plan, parse_plan
from agent.run.admission import lease_keys
from agent.run.finish import RETURN_BACKSTOP_S, reconnector
from agent.run.kernel.approval import Approval, ApprovalKeys, Spend
from agent.run.kernel.facts import JournalFacts, journal_facts, late_writes
from agent.run.kernel.lease import Leases, LeaseTable
from agent.run.kernel.plant import plant_guard
from agent.run.kernel.returning import (
    CvWatch,
    ReturnOutcome,
    ReturnReport,
    ReturnStatus,
    WatchdogFate,
    return_and_release,
)
from agent.run.kernel.state import FINAL, RunState, StateMachine
from agent.run.record.clock import Clock
from agent.run.record.events import RecoveryEvent
from agent.run.record.journal import Journal, UnwritableJournal
from agent.run.record.rundir import RunDir
from agent.run.record.shield import shielded, timed_out

__all__ = [
    "JournalFacts",
    "Recovered",
    "RecoveryScan",
    "journal_facts",
    "mapped_otherwise",
    "recover",
    "recover_all",
]

_log = get_logger(__name__)


@dataclass(frozen=True)
class Recovered:
    """One unfinished run after recovery.

    Attributes
    ----------
    run_dir
        Its directory.
    died_in
        The state it was in when its agent died (or its return stopped).
    returns
        What became of each MV.
    state
        The state journalled now (ABORTED, FAILED, or RETURN_PENDING again).
    watchdog
        What became of the DCS watchdog.
    """

    run_dir: RunDir
    died_in: RunState | None
    returns: tuple[ReturnOutcome, ...]
    state: RunState
    watchdog: WatchdogFate = WatchdogFate.NONE


@dataclass(frozen=True)
class RecoveryScan:
    """What :func:`recover_all` did.

    Attributes
    ----------
    recovered
        The runs taken up.
    set_aside
        ``(run directory, why)`` of those that could not be trusted or read.
    skipped
        ``(run directory, why)`` of those left for later (another server, another agent
        on it, the DCS unreachable, another tag map).
    mapped_otherwise
        Those of ``skipped`` whose plan maps its tags onto other nodes than the client
        given: each is recovered through a client of its own plan, never this one.
    """

    recovered: tuple[Recovered, ...] = ()
    set_aside: tuple[tuple[RunDir, str], ...] = field(default=())
    skipped: tuple[tuple[RunDir, str], ...] = field(default=())
    mapped_otherwise: tuple[RunDir, ...] = field(default=())


def _trusted_plan(rd: RunDir, keys: ApprovalKeys) -> Plan:
    """The run's plan, if the run is this agent's under a genuine approval.

    Raises
    ------
    ApprovalError
        No approval, or one that does not verify for exactly this plan.
    DataFileError
        No readable plan.
    """
    # One read: the content hashed is the content used (a file swapped between two reads
    # would have an approved copy checked and another one run).
    content = rd.read_json("plan.json")
    plan = parse_plan(content, str(rd.path / "plan.json"))
    approval = Approval.load(rd.path / "approval.json")
    # The hash of plan.json as written (the approved content), not of its re-parse: a run
    # left by the previous version, whose plans had fewer fields, is still this agent's.
    approval.check_genuine(plan, keys, content=content)
    if approval.max_runs is not None:  # the service's: the run's use of it signed too
        Spend.load(rd.path / "spend.json").check(approval, keys)
    return plan


async def _untrusted_initials(plan: Plan, facts: JournalFacts, dcs: DcsClient) -> dict[str, str]:
    """MVs whose journalled initial value recovery will not walk to, and why."""
    out: dict[str, str] = {}
    for mv in plan.mvs:
        value = facts.initial.get(mv.node)
        if value is None:
            continue
        if not mv.low <= value <= mv.high:
            out[mv.node] = (
                f"{mv.node}: the journal's initial value {value:g} is outside the approved "
                f"{mv.low:g} .. {mv.high:g}: not trusted, not written — the operator must check"
            )
            continue
        meta = await dcs.meta(mv.node)
        if meta.eu_range is not None and not meta.eu_range[0] <= value <= meta.eu_range[1]:
            lo, hi = meta.eu_range
            out[mv.node] = (
                f"{mv.node}: the journal's initial value {value:g} is outside the instrument "
                f"range {lo:g} .. {hi:g}: not trusted, not written — the operator must check"
            )
    return out


async def recover(
    rd: RunDir,
    dcs: DcsClient,
    clock: Clock,
    keys: ApprovalKeys,
    *,
    leases: Leases | None = None,
) -> Recovered:
    """Apply the return rule to one unfinished run and journal how it ended.

    Parameters
    ----------
    rd
        A run directory whose journal does not end in a final state.
    dcs
        A connected client of the run's server, through the run's own tag map.
    clock
        The clock (steps of the ramp are one scan apart in it).
    keys
        The agent's approval key: only runs it approved are touched.
    leases
        The lease table (default: ``.leases`` beside the run directory).

    Raises
    ------
    ApprovalError
        The run is not this agent's under a genuine approval (nothing is written).
    DataFileError
        The directory holds no readable plan or approval.
    LeaseError
        Another run or recovery holds one of its MVs or its watchdog, or its agent is
        still alive (it holds the run's lock).
    GuardRefusedError
        ``dcs`` maps the run's tags onto other nodes than its plan does (nothing is read).
    StepAgentError
        When the run already finished.
    """
    plan = _trusted_plan(rd, keys)
    if (why := mapped_otherwise(plan, dcs)) is not None:
        raise GuardRefusedError(f"{rd.path.name}: {why}")
    table = leases or LeaseTable(rd.path.parent / ".leases")
    # The run's lock refuses a run whose agent is alive; the leases, another recovery.
    with rd.hold(), table.hold(lease_keys(plan), f"recovery of {rd.path.name}"):
        facts = journal_facts(Journal.load(rd.journal).events)  # read under the lock
        if facts.state in FINAL:
            raise StepAgentError(f"{rd.path}: the run finished ({facts.state}); nothing to do")
        return await _recover(rd, plan, facts, dcs, clock)


async def _recover(
    rd: RunDir, plan: Plan, facts: JournalFacts, dcs: DcsClient, clock: Clock
) -> Recovered:
    refused = await _untrusted_initials(plan, facts, dcs)
    try:
        journal: Journal = Journal(rd.journal)  # closes a torn last line before appending
    except RecordError as exc:
        # The way back must not depend on the disk: walk anyway, journalling nothing.
        _log.error("journal cannot be opened; recovering without it", reason=str(exc))
        journal = UnwritableJournal(rd.journal, str(exc))
    try:
        died = facts.state or RunState.PRECHECK
        try:
            journal.append(RecoveryEvent(facts.state, os.getpid(), clock.now()))
        except RecordError as exc:
            _log.error("recovery not journalled; going on", run=str(rd.path), reason=str(exc))

        def restarted() -> bool:  # the server's start time differs from the test's
            now, then = dcs.server_started, facts.server_started
            return now is not None and then is not None and now != then

        guard = plant_guard(plan, dcs, journal, clock.now, restarted=restarted)
        trusted = {n: v for n, v in facts.initial.items() if n not in refused}
        await guard.resume(
            trusted,
            {n: facts.last[n] for n in trusted},
            {n: v for n, v in facts.in_flight.items() if n in trusted},
            armed=facts.armed,
            count=facts.count,
            previous_count=facts.previous_count,
            late=late_writes(facts, trusted, guard.monotonic),
        )
        before_test = died in (RunState.PRECHECK, RunState.APPROVED)
        if before_test and not any(guard.wrote(n) for n in trusted) and not facts.armed:
            sm = StateMachine(journal, clock.now, resume=died)
            why = f"recovered after the agent died in {died}: nothing had been moved"
            sm.to(RunState.ABORTED, why, best_effort=True)
            return Recovered(rd, facts.state, (), sm.state)
        # A journal that moved something before RUNNING is walked back as from RUNNING.
        sm = StateMachine(journal, clock.now, resume=RunState.RUNNING if before_test else died)
        if sm.state in (RunState.RUNNING, RunState.RETURN_PENDING):
            sm.to(RunState.RETURNING, f"recovery of a run that died in {died}", best_effort=True)
        extra = tuple(
            ReturnOutcome(n, ReturnStatus.REFUSED, facts.initial[n], math.nan, why)
            for n, why in refused.items()
        )
        try:
            report = await shielded(
                return_and_release(
                    guard,
                    clock,
                    reconnect=reconnector(dcs, clock),
                    lost=dcs.lost.is_set,
                    watch=CvWatch(plan, dcs.read),
                    deadline_s=plan.run.return_timeout_s,
                    also=extra,
                ),
                plan.run.return_timeout_s + RETURN_BACKSTOP_S,
            )
        except (TimeoutError, asyncio.CancelledError) as exc:
            if not timed_out(exc):
                raise
            report = ReturnReport(extra, WatchdogFate.LEFT_ARMED, ())
            if sm.state is RunState.RETURNING:
                why = "recovery: the return was not confirmed in time"
                sm.to(RunState.RETURN_PENDING, why, best_effort=True)
            if isinstance(exc, asyncio.CancelledError):
                raise  # cancelled meanwhile: journalled, and the cancel goes on
            return Recovered(rd, facts.state, report.outcomes, sm.state, report.watchdog)
        return _close(rd, sm, died, facts, report)
    finally:
        journal.close()


def _close(
    rd: RunDir, sm: StateMachine, died: RunState, facts: JournalFacts, report: ReturnReport
) -> Recovered:
    """Journal how the recovery ended (through the state machine's checks)."""
    told = "; ".join(r.message for r in report.outcomes) or "no MV had been moved"
    reason = f"recovered after the agent died in {died}: {told}"
    facts_out = {
        "returns": [r.to_dict() for r in report.outcomes],
        "watchdog": report.watchdog.value,
    }
    if sm.state is RunState.FITTING:
        why = f"{reason}; the fit was not made — 'stepagent fit {rd.path}'"
        sm.to(RunState.FAILED, why, best_effort=True, **facts_out)
    elif report.retryable:
        sm.to(RunState.RETURN_PENDING, reason, best_effort=True, **facts_out)
    elif report.confirmed:
        sm.to(RunState.ABORTED, reason, best_effort=True, **facts_out)
    else:
        sm.to(RunState.FAILED, reason, best_effort=True, **facts_out)
    log = _log.warning if sm.state is RunState.ABORTED else _log.error
    log("unfinished run recovered", run=str(rd.path), state=sm.state.value, reason=reason)
    return Recovered(rd, facts.state, report.outcomes, sm.state, report.watchdog)


def mapped_otherwise(plan: Plan, dcs: DcsClient) -> str | None:
    """Why ``dcs`` must not recover a run of ``plan``: it reads the plan's logical tags
    from other nodes (another unit's plan, with its own tag map, on the same server),
    so the walk back would take another loop's values for this one's; ``None`` when it
    reads them as the plan does."""
    if dict(plan.tags) == dcs.node_ids:
        return None
    return (
        "its plan maps its tags onto other nodes than this connection does; it is "
        "recovered through a connection of its own plan"
    )


async def recover_all(
    runs_dir: Path,
    dcs: DcsClient,
    clock: Clock,
    keys: ApprovalKeys,
    *,
    leases: Leases | None = None,
) -> RecoveryScan:
    """Recover every unfinished run under ``runs_dir`` whose plan names this server.

    A directory that cannot be trusted or read is set aside (``SET_ASIDE`` says why) and
    the others are recovered all the same; one held by another agent is left alone.
    """
    recovered: list[Recovered] = []
    aside: list[tuple[RunDir, str]] = []
    skipped: list[tuple[RunDir, str]] = []
    scan = RunDir.scan(runs_dir)
    for rd, why in scan.unreadable:
        rd.set_aside(f"unreadable: {why}")
        aside.append((rd, why))
    otherwise: list[RunDir] = []
    for rd in scan.unfinished:
        try:
            plan = rd.plan()
            endpoint = plan.server.endpoint
            if endpoint != dcs.endpoint:
                skipped.append((rd, f"a run on another server ({endpoint})"))
                continue
            if (mapped := mapped_otherwise(plan, dcs)) is not None:
                skipped.append((rd, mapped))
                otherwise.append(rd)
                continue
            recovered.append(await recover(rd, dcs, clock, keys, leases=leases))
        except LeaseError as exc:
            skipped.append((rd, str(exc)))
        except DcsError as exc:
            skipped.append((rd, f"the DCS could not be reached ({exc}); try again"))
        except (ConfigError, GuardRefusedError, RecordError) as exc:
            # Not this agent's, not a plan of this version, a journal naming MVs its plan
            # does not, unreadable: one line, and the others are still recovered.
            why = f"not recovered: {exc}"
            rd.set_aside(why)
            aside.append((rd, why))
    return RecoveryScan(tuple(recovered), tuple(aside), tuple(skipped), tuple(otherwise))
