"""The step test itself: one task group per run, and a shielded way back.

:func:`execute` takes a connected DCS client and an approved plan through the states of
:mod:`agent.safety.state`. While RUNNING, one task group (:mod:`agent.run.tasks`) holds

- the **writer**, which makes the designed moves through the guard;
- the **recorder**, which reads every plan tag at each scan into ``data.csv`` (a failed
  read is a gap row; it then tries to reconnect);
- the **monitor**, which judges each recorded scan (:class:`~agent.safety.monitor.Monitor`)
  before the recorder takes the next — so an abort acts on the scan that showed it;
- the **heartbeat**, which refreshes the DCS watchdog, where the plan names one;
- the **stop watch**, which turns an operator abort (signal, API) into an abort.

Any of them ending the test (an abort) or failing (an internal error) cancels the
others; then, shielded from cancellation and bounded in wall time, every moved MV goes
back to its value before the test — unless the operator has taken over, when the agent
does not write and says so. A completed test is then fitted and exported.

Before anything is read the run takes its leases (each MV, the watchdog) and refuses an
MV that another unfinished run has not returned; before the first move it makes sure the
DCS watchdog is not armed by someone else. A return that cannot finish leaves the run
RETURN_PENDING for ``stepagent recover``; a full disk ends the test and the return goes
on without the journal; a DCS restart ends it as what it is, never as an operator
takeover.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any, Protocol

import structlog

from agent.checks.gate import run_gate
from agent.dcs.client import DcsClient, node_identity
from agent.errors import (
    ApprovalError,
    GuardRefusedError,
    LeaseError,
    PlanError,
    RecordError,
    StepAgentError,
)
from agent.fits.sufficiency import Sufficiency, periods_s
from agent.logs import get_logger
from agent.plan import Plan
from agent.record.clock import Clock
from agent.record.journal import Journal
from agent.record.recorder import Recorder
from agent.record.rundir import RunDir
from agent.record.shield import shielded, timed_out
from agent.record.tail import record_after, record_while
from agent.run.parts.moves import Move, planned_moves
from agent.run.parts.progress import Progress
from agent.run.parts.shared import Online, Restarts, RunningTest
from agent.run.tasks import leaves, run_tasks
from agent.safety.approval import Approval, ApprovalKeys, Spend
from agent.safety.facts import journal_facts
from agent.safety.guard import Guard, plant_guard
from agent.safety.lease import Leases, LeaseTable, lease_key
from agent.safety.monitor import Abort, AbortCause
from agent.safety.returning import (
    CvWatch,
    ReturnOutcome,
    ReturnReport,
    ReturnStatus,
    return_and_release,
)
from agent.safety.state import RunState, StateMachine
from agent.safety.stopswitch import abort_of
from agent.signals.plan_design import design_plan

__all__ = [
    "Move",
    "Progress",
    "RunObserver",
    "RunOutcome",
    "execute",
    "lease_keys",
    "plan_node",
    "planned_moves",
    "reconnector",
]

_log = get_logger(__name__)
RETURN_BACKSTOP_S = 30.0  # wall time past return_timeout_s before the walk is cut, s


class RunObserver(Protocol):
    """Who follows a run from outside (the service): its directory, then every state."""

    def created(self, rd: RunDir) -> None:
        """The run directory exists (before anything is read from the plant)."""
        ...

    def state_changed(self, state: RunState, reason: str) -> None:
        """The run entered ``state``."""
        ...


@dataclass(frozen=True)
class RunOutcome:
    """How a run ended.

    Attributes
    ----------
    run_dir
        Its directory.
    state
        DONE, ABORTED or FAILED.
    reason
        Why, in words.
    abort
        The monitor's (or the operator's) verdict, when the test ended early.
    returns
        What became of each MV.
    models
        The ``models.json`` document (DONE only).
    """

    run_dir: RunDir
    state: RunState
    reason: str
    abort: Abort | None = None
    returns: tuple[ReturnOutcome, ...] = ()
    models: dict[str, Any] | None = None


def plan_node(plan: Plan, tag: str) -> str:
    """The node a logical tag of ``plan`` names on its server, through its tag map (see
    :func:`~agent.dcs.client.node_identity`): what leases and pending returns compare,
    so that two plans calling one node by different names are held apart."""
    return node_identity(tag, plan.tags, plan.server.namespace_uri)


def lease_keys(plan: Plan) -> list[str]:
    """What a run or recovery of ``plan`` must hold: each MV's node, and the DCS
    watchdog's (by the node, not the plan's logical name)."""
    nodes = [mv.node for mv in plan.mvs]
    if plan.run.heartbeat is not None:
        nodes.append(plan.run.heartbeat.node)
    return [lease_key(plan.server.endpoint, plan_node(plan, n)) for n in nodes]


def _unreturned(plan: Plan, runs: Path) -> None:
    """Refuse an MV that an unfinished run (its agent gone) has not returned, and a DCS
    watchdog it left armed (recovering it may disarm that watchdog).

    Raises
    ------
    LeaseError
        Naming the run and the MV or watchdog: recover it first.
    """
    # By node, not by logical name: another plan may call the same node otherwise.
    mine = {plan_node(plan, mv.node): mv.node for mv in plan.mvs}
    hb = plan.run.heartbeat
    for rd in RunDir.scan(runs).unfinished:
        try:
            other = rd.plan()
        except StepAgentError:
            continue  # unreadable: recovery sets it aside; it never moved this plan's MVs
        if other.server.endpoint != plan.server.endpoint:
            continue
        shared = {mine[n] for n in mine.keys() & {plan_node(other, mv.node) for mv in other.mvs}}
        other_hb = other.run.heartbeat
        same_watchdog = (
            hb is not None
            and other_hb is not None
            and plan_node(other, other_hb.node) == plan_node(plan, hb.node)
        )
        if same_watchdog and journal_facts(Journal.read(rd.journal)).armed:
            shared.add(hb.node if hb else "")
        if shared:
            raise LeaseError(
                f"{', '.join(sorted(shared))}: run {rd.path} did not finish its return "
                f"({rd.state()}); recover it first (stepagent recover)"
            )


async def _check_nodes(plan: Plan, dcs: DcsClient) -> None:
    """Refuse a plan naming a tag the server does not have, before anything is written.

    Raises
    ------
    PlanError
        Naming the first unknown tag.
    """
    hb = plan.run.heartbeat
    tags = plan.recorded_tags()
    if hb is not None:
        tags += [hb.node] + ([hb.state_node] if hb.state_node else [])
    readings = await dcs.read(tags)
    for tag, r in readings.items():
        if r.status in ("BadNodeIdUnknown", "BadNodeIdInvalid"):
            raise PlanError(
                plan.name,
                "tags",
                tag,
                f"the server at {dcs.endpoint} has no such node ({r.status})",
            )


async def _watchdog_idle(plan: Plan, dcs: DcsClient) -> None:
    """Refuse to arm a DCS watchdog somebody else has armed.

    Raises
    ------
    LeaseError
        When the watchdog's state (or, without a state node, its counter) says armed.
    """
    hb = plan.run.heartbeat
    if hb is None:
        return
    node = hb.state_node or hb.node
    r = (await dcs.read([node]))[node]
    if not r.good or not math.isfinite(r.value):
        raise LeaseError(f"{node} cannot be read ({r.status}): the watchdog's state is unknown")
    armed = round(r.value) in hb.armed_states if hb.state_node else round(r.value) != 0
    if armed:
        raise LeaseError(
            f"{node} is {r.value:g}: the DCS watchdog is armed by another agent (or was left "
            "armed); the test cannot start — see that the other agent has finished"
        )


async def _tag_meta(dcs: DcsClient, tags: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for t in tags:
        m = await dcs.meta(t)
        out[t] = {"eu_range": list(m.eu_range) if m.eu_range else None, "units": m.units}
    return out


async def execute(
    plan: Plan,
    approval: Approval,
    dcs: DcsClient,
    clock: Clock,
    runs: Path,
    *,
    keys: ApprovalKeys,
    stop: asyncio.Event | None = None,
    progress: Callable[[Progress], None] | None = None,
    fit: bool = True,
    leases: Leases | None = None,
    observer: RunObserver | None = None,
    spend: Spend | None = None,
) -> RunOutcome:
    """Run one step test from the gate to the models.

    Parameters
    ----------
    plan
        The plan.
    approval
        The operator's signed approval of exactly this plan.
    dcs
        A connected client of the plan's server.
    clock
        Wall clock on a plant, :class:`~agent.record.clock.LockstepClock` on the simulation.
    runs
        Directory under which the run directory is created.
    keys
        The agent's approval key, which must have signed ``approval``.
    stop
        Set it to abort the test (Ctrl-C, SIGTERM, the API).
    progress
        Called after every scan with where the test is.
    fit
        Fit and export the models when the test completes.
    leases
        The lease table (default ``runs/.leases``).
    observer
        Told of the run directory once it exists and of every state (the service).
    spend
        This run's signed use of ``approval``, when the approval counts its runs (the
        service's): kept in the run directory (``spend.json``) for recovery.

    Returns
    -------
    RunOutcome
        The final state; the run directory holds the rest.

    Raises
    ------
    ApprovalError
        The approval does not verify, is not for this plan, has expired or not begun,
        or counts its runs and ``spend`` is not a genuine one of them: nothing is read.
    LeaseError
        Another run holds an MV or the watchdog (by lease, or the DCS says its watchdog is
        armed), or has not returned an MV: nothing moved, no run directory.
    PlanError
        The server has no node the plan names (no run directory is made).
    """
    stop = stop or asyncio.Event()
    approval.check(plan, keys, clock.now())
    if approval.max_runs is not None:
        if spend is None:
            raise ApprovalError(
                f"the approval by {approval.approved_by} covers {approval.max_runs} run(s): "
                "a run needs its signed record of one"
            )
        spend.check(approval, keys)
    table = leases or LeaseTable(runs / ".leases")
    with table.hold(lease_keys(plan), f"a run of {plan.name!r}"):
        _unreturned(plan, runs)
        await _check_nodes(plan, dcs)
        await _watchdog_idle(plan, dcs)
        rd = RunDir.create(runs, plan, clock.now())
        if observer is not None:
            observer.created(rd)
        # alive while this runs: no other agent will "recover" it; every log line of it
        # carries its run_id (the run directory's name)
        with rd.hold(), structlog.contextvars.bound_contextvars(run_id=rd.path.name):
            return await _execute(
                plan, approval, keys, dcs, clock, rd, stop, progress, fit, observer, spend
            )


async def _execute(
    plan: Plan,
    approval: Approval,
    keys: ApprovalKeys,
    dcs: DcsClient,
    clock: Clock,
    rd: RunDir,
    stop: asyncio.Event,
    progress: Callable[[Progress], None] | None,
    fit: bool,
    observer: RunObserver | None = None,
    spend: Spend | None = None,
) -> RunOutcome:
    if spend is not None:  # before the approval: recovery finds one only with the other
        spend.save(rd.path / "spend.json")
    approval.save(rd.path / "approval.json")
    journal = Journal(rd.journal)
    sm = StateMachine(journal, clock.now, listener=observer.state_changed if observer else None)
    restarts = Restarts(dcs)
    guard = plant_guard(
        plan, dcs, journal, clock.now, restarted=restarts, approved_until=approval.expires_at
    )
    abort: Abort | None = None
    failure: BaseException | None = None
    recorder: Recorder | None = None
    test: RunningTest | None = None
    end_facts: dict[str, Any] = {}  # how a complete test ended (a plan with stop_when)
    try:
        report = await run_gate(plan, dcs)
        rd.write_json("precheck.json", report.to_dict())
        if not report.go:
            failed = [r.message for r in report.results if r.status.value == "FAIL"]
            sm.to(RunState.ABORTED, "pre-test gate NO-GO: " + "; ".join(failed))
            return RunOutcome(rd, sm.state, sm.reason)
        try:
            approval.check(plan, keys, clock.now())
        except GuardRefusedError as exc:
            sm.to(RunState.ABORTED, str(exc))
            return RunOutcome(rd, sm.state, sm.reason)
        sm.to(
            RunState.APPROVED,
            f"approved by {approval.approved_by} until {approval.expires_at.isoformat()}",
        )
        tags = plan.recorded_tags()
        meta = await _tag_meta(dcs, tags)
        rd.write_json("tags.json", meta)
        initial = await guard.start()
        designs = design_plan(plan, bases=initial)
        schedules = {d.mv: d.schedule for d in designs}
        baseline = plan.baseline_duration_s()
        # In whole scans: the test ends on the scan grid, where the return's rows go on.
        signal_s = max(s.duration_s for s in schedules.values())
        duration = baseline + math.ceil(signal_s / plan.scan_s - 1e-9) * plan.scan_s
        ends = clock.now() + timedelta(seconds=duration)
        if ends > approval.expires_at:
            sm.to(
                RunState.ABORTED,
                f"the approval by {approval.approved_by} expires at "
                f"{approval.expires_at.isoformat()}, before the test would end at "
                f"{ends.isoformat()}: approve it for longer",
            )
            return RunOutcome(rd, sm.state, sm.reason)
        extended = _extension_s(plan, duration, (approval.expires_at - clock.now()).total_seconds())
        played = (
            {
                mv: sch.repeated(extended - baseline, duration - baseline)
                for mv, sch in schedules.items()
            }
            if extended > duration
            else schedules
        )
        rd.write_json(
            "schedule.json",
            {
                d.mv: {
                    "starts_at_s": baseline,  # the schedule's 0, from the run's first scan
                    "kind": d.schedule.kind,
                    "rule": d.schedule.rule,
                    "base": d.schedule.base,
                    "times_s": list(d.schedule.times_s),
                    "values": list(d.schedule.values),
                    "duration_s": d.schedule.duration_s,
                    # played again from its start up to this, when the plan's target is
                    # not met at the planned end (stop_when.max_duration_s)
                    "extends_to_s": extended - baseline if extended > duration else None,
                }
                for d in designs
            },
        )
        moves = planned_moves(played, initial, starts_at_s=baseline)
        online = None
        if plan.stop_when is not None:
            kinds = {mv: (sch.kind, sch.duration_s) for mv, sch in schedules.items()}
            online = Online(duration - baseline, periods_s(plan, kinds), meta)
        started = dcs.server_started.isoformat() if dcs.server_started else None
        planned_moves_n = sum(1 for m in moves if m.t_s < duration)
        going_on = (
            f"; up to {len(moves)} moves over {extended / 3600:.2f} h while the models are "
            "not good enough"
            if extended > duration
            else ""
        )
        early = "; it ends early once the models are good enough" if plan.stop_when else ""
        sm.to(
            RunState.RUNNING,
            f"{planned_moves_n} moves over {duration / 3600:.2f} h, the first after a baseline "
            f"of {baseline / 60:.1f} min{early}{going_on}",
            start=initial,
            server_started=started,  # how recovery tells a restart since the test began
        )
        try:
            recorder = Recorder(
                rd.data,
                plan.recorded_tags(),
                trace=guard.trace,
                written=[mv.node for mv in plan.mvs],
                scan_s=plan.scan_s,
                test_starts=clock.now() + timedelta(seconds=baseline),
            )
        except OSError as exc:
            abort = Abort(AbortCause.RECORD_FAILED, f"data.csv cannot be created ({exc})")
        else:
            test = RunningTest(
                plan,
                guard,
                dcs,
                clock,
                rd,
                moves,
                duration,
                stop,
                progress,
                restarts,
                recorder,
                extended_s=extended if extended > duration else 0.0,
                online=online,
                journal=journal,
                initial=initial,
            )
            ended = await run_tasks(test)
            abort, sufficient = ended.abort, ended.sufficient
            if abort is None and plan.stop_when is not None:
                end_facts = _end_facts(sufficient, test.live.verdict, extended > duration)
    except asyncio.CancelledError:
        abort = abort_of(stop, "the run was cancelled")  # by whom, if its switch says
        raise
    except Exception as exc:  # any failure must still end in the return below
        failure = leaves(exc)[0]
        if isinstance(failure, RecordError):
            abort = Abort(AbortCause.RECORD_FAILED, str(failure))
        elif not isinstance(failure, StepAgentError):
            _log.exception("internal error in the run", run=str(rd.path))
    finally:
        try:
            outcome = await _finish(
                plan, guard, dcs, clock, rd, sm, abort, failure, fit, recorder, stop, end_facts
            )
        finally:
            if recorder is not None:
                recorder.close()  # never raises
            journal.close()
            if test is not None:  # after the return, which it must never hold up
                await test.watcher.close()  # bounded, never raises
    if failure is not None and not isinstance(failure, StepAgentError):
        raise failure  # a bug: the MVs are back, now show its traceback
    return outcome


async def _finish(
    plan: Plan,
    guard: Guard,
    dcs: DcsClient,
    clock: Clock,
    rd: RunDir,
    sm: StateMachine,
    abort: Abort | None,
    failure: BaseException | None,
    fit: bool,
    recorder: Recorder | None = None,
    stop: asyncio.Event | None = None,
    end_facts: dict[str, Any] | None = None,
) -> RunOutcome:
    """RETURNING and after: the MVs back (shielded, time-boxed), then the final state.

    ``end_facts`` (a complete test of a plan with ``stop_when``) are journalled with
    RETURNING: ``ended`` (``sufficient``, ``planned_end`` or ``extended_end``) and the
    last refit's verdict.

    ``data.csv`` goes on through the return (``return`` rows) and, after a complete
    test, for the settle after it (``after`` rows) before the fit.

    Every journal write from here on is best effort: the return never waits on the disk.
    """
    if sm.state in (RunState.DONE, RunState.ABORTED, RunState.FAILED):
        return RunOutcome(rd, sm.state, sm.reason)
    if failure is not None and abort is None:
        abort = Abort(AbortCause.INTERNAL_ERROR, f"{type(failure).__name__}: {failure}")
    if sm.state is not RunState.RUNNING:
        # Nothing was moved: refused at the start (an MV outside its limits, the watchdog
        # armed by another agent) is ABORTED, an agent failure FAILED.
        reason = abort.message if abort else "ended before any write"
        refused = isinstance(failure, GuardRefusedError) or failure is None
        final = RunState.ABORTED if refused else RunState.FAILED
        sm.to(final, reason, best_effort=True)
        return RunOutcome(rd, sm.state, sm.reason, abort)
    facts = {} if abort else dict(end_facts or {})
    complete = str(facts.pop("reason", "test complete"))
    sm.to(RunState.RETURNING, abort.message if abort else complete, best_effort=True, **facts)

    async def way_back() -> RunOutcome:
        walk = _return(guard, dcs, clock)
        report = await (walk if recorder is None else record_while(recorder, dcs, clock, walk))
        return _after_return(rd, sm, abort, report, fit)

    def not_confirmed() -> None:
        sm.to(
            RunState.RETURN_PENDING,
            f"the return was not confirmed within {plan.run.return_timeout_s:g} s: check the "
            "MVs; 'stepagent recover' takes it up again",
            best_effort=True,
        )

    try:
        outcome = await shielded(way_back(), plan.run.return_timeout_s + RETURN_BACKSTOP_S)
    except TimeoutError:
        not_confirmed()
        return RunOutcome(rd, sm.state, sm.reason, abort)
    except asyncio.CancelledError as exc:
        # The return and its state were made, shielded; a complete test is not fitted.
        stopped: RunState = sm.state  # moved on inside way_back()
        if timed_out(exc):
            not_confirmed()
        elif stopped is RunState.FITTING:
            why = f"test complete, MVs returned; not fitted (stopped) — 'stepagent fit {rd.path}'"
            sm.to(RunState.DONE, why, best_effort=True)
        raise
    after: RunState = sm.state
    if after is not RunState.FITTING:
        return outcome
    if recorder is not None:
        try:
            await _settle_after(plan, recorder, dcs, clock, stop or asyncio.Event())
        except asyncio.CancelledError:
            # The MVs are back and journalled; a complete test cancelled before its fit
            # began is DONE with its data, for a later 'stepagent fit'.
            why = f"test complete, MVs returned; not fitted (stopped) — 'stepagent fit {rd.path}'"
            sm.to(RunState.DONE, why, best_effort=True)
            raise
        finally:
            recorder.close()  # the last row on disk before the fit reads the file
    return await _fit(rd, sm, outcome)


async def _settle_after(
    plan: Plan, recorder: Recorder, dcs: DcsClient, clock: Clock, stop: asyncio.Event
) -> None:
    """The plant settling after a complete test's return, into ``data.csv``."""
    seconds = plan.after_duration_s()
    if seconds <= 0:
        return
    _log.info("recording the settle after the return", minutes=round(seconds / 60.0, 1))
    rows, cut = await record_after(recorder, dcs, clock, seconds, stop)
    if cut:
        _log.info("settle after the return cut short by a stop", rows=rows)


def _extension_s(plan: Plan, duration: float, approved_s: float) -> float:
    """How long the test may go on in all when its target is not met at the planned end,
    s from the run's first scan, in whole scans: ``stop_when.max_duration_s``, cut to
    what the approval still allows (``duration`` when there is no extension)."""
    longest = plan.longest_duration_s()
    if plan.stop_when is None or longest <= plan.max_duration_s:
        return duration
    scan = plan.scan_s
    extended = math.ceil(longest / scan - 1e-9) * scan
    allowed = math.floor(approved_s / scan + 1e-9) * scan
    if allowed < extended:
        _log.warning(
            "the extension is cut to the approval",
            asked_h=round(extended / 3600.0, 2),
            approved_h=round(allowed / 3600.0, 2),
        )
    return max(duration, min(extended, allowed))


def _end_facts(
    sufficient: Sufficiency | None, last: Sufficiency | None, extended: bool
) -> dict[str, Any]:
    """How a complete test of a plan with ``stop_when`` ended, for the journal (and
    ``models.json``): early with its models good enough, or at its (extended) end with
    the pairs that were not, from the last refit."""
    if sufficient is not None:
        return {
            "reason": f"test complete, models sufficient: {sufficient.reason}",
            "ended": "sufficient",
            "verdict": sufficient.to_dict(),
        }
    ended = "extended_end" if extended else "planned_end"
    where = "the extension's end" if extended else "the planned end"
    why = "no refit had a verdict yet" if last is None else last.reason
    return {
        "reason": f"test complete at {where}, target not met ({why})",
        "ended": ended,
        "verdict": last.to_dict() if last is not None else None,
    }


def _after_return(
    rd: RunDir,
    sm: StateMachine,
    abort: Abort | None,
    report: ReturnReport,
    fit: bool,
) -> RunOutcome:
    """The state after the return, from what it achieved: final, or FITTING (journalled
    here, inside the return's shield, so a cancel cannot leave the run RETURNING)."""
    returns = report.outcomes
    for r in returns:
        say = (
            _log.info if r.status in (ReturnStatus.RETURNED, ReturnStatus.UNMOVED) else _log.warning
        )
        say("MV after the test", node=r.node, status=r.status.value, message=r.message)
    facts: dict[str, Any] = {
        "returns": [r.to_dict() for r in returns],
        "watchdog": report.watchdog.value,
    }
    disk = (
        f"; the journal could not be written on the way back ({report.journal_failures[0]})"
        if report.journal_failures
        else ""
    )
    if report.retryable:
        stuck = "; ".join(r.message for r in returns if r.status is not ReturnStatus.RETURNED)
        if abort is not None:
            facts["cause"] = abort.cause.value
        sm.to(RunState.RETURN_PENDING, stuck + disk, best_effort=True, **facts)
        return RunOutcome(rd, sm.state, sm.reason, abort, returns)
    if not report.confirmed:  # unknown after a restart: nothing the agent can do
        unknown = "; ".join(r.message for r in returns if r.status is ReturnStatus.UNKNOWN)
        why = abort.message if abort else "the DCS restarted"
        cause = abort.cause.value if abort else AbortCause.SERVER_RESTARTED.value
        sm.to(RunState.ABORTED, f"{why}: {unknown}{disk}", best_effort=True, cause=cause, **facts)
        return RunOutcome(rd, sm.state, sm.reason, abort, returns)
    if abort is not None:
        agent_failed = abort.cause in (AbortCause.INTERNAL_ERROR, AbortCause.RECORD_FAILED)
        final = RunState.FAILED if agent_failed else RunState.ABORTED
        sm.to(final, abort.message + disk, best_effort=True, cause=abort.cause.value, **facts)
        return RunOutcome(rd, sm.state, sm.reason, abort, returns)
    if not fit:
        sm.to(RunState.FITTING, "fit not asked for", best_effort=True)
        sm.to(RunState.DONE, "test complete, MVs returned" + disk, best_effort=True, **facts)
        return RunOutcome(rd, sm.state, sm.reason, None, returns)
    sm.to(RunState.FITTING, "test complete, MVs returned" + disk, best_effort=True, **facts)
    return RunOutcome(rd, sm.state, sm.reason, None, returns)


async def _fit(rd: RunDir, sm: StateMachine, returned: RunOutcome) -> RunOutcome:
    """FITTING: the models of a complete test, then DONE (or FAILED: the data stay)."""
    returns = returned.returns
    from agent.fits.fitting import fit_run

    try:
        models = await asyncio.to_thread(fit_run, rd)
    except Exception as exc:  # the plant is safe; the data stay for a re-fit
        _log.exception("fit failed", run=str(rd.path))
        sm.to(
            RunState.FAILED,
            f"the fit failed ({type(exc).__name__}: {exc}); data kept",
            best_effort=True,
        )
        return RunOutcome(rd, sm.state, sm.reason, None, returns)
    sm.to(RunState.DONE, f"{len(models['models'])} models written", best_effort=True)
    return RunOutcome(rd, sm.state, sm.reason, None, returns, models)


def reconnector(dcs: DcsClient, clock: Clock) -> Callable[[], Awaitable[None]]:
    """Reconnects ``dcs`` with backoff, waiting in the run's clock (the return's and
    recovery's way back to a lost DCS)."""

    async def reconnect() -> None:
        async def wait(seconds: float) -> None:
            await clock.sleep_until(clock.now() + timedelta(seconds=seconds))

        await dcs.reconnect(attempts=3, first_delay_s=2.0, sleep=wait)

    return reconnect


async def _return(guard: Guard, dcs: DcsClient, clock: Clock) -> ReturnReport:
    """Every MV back (reconnecting with backoff when the connection was lost), the CVs
    watched on the way, the watchdog released when that is safe."""
    return await return_and_release(
        guard,
        clock,
        reconnect=reconnector(dcs, clock),
        lost=dcs.lost.is_set,
        watch=CvWatch(guard.plan, dcs.read),
        deadline_s=guard.plan.run.return_timeout_s,
    )
