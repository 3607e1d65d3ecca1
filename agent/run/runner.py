"""The step test itself: one task group per run, and a shielded way back.

:func:`execute` takes a connected DCS client and an approved plan through the states of
:mod:`agent.run.kernel.state`. While RUNNING, one task group (:mod:`agent.run.tasks`) holds

- the **writer**, which makes the designed moves through the guard;
- the **recorder**, which reads every plan tag at each scan into ``data.csv`` (a failed
  read is a gap row; it then tries to reconnect);
- the **monitor**, which judges each recorded scan (:class:`~agent.run.kernel.monitor.Monitor`)
  before the recorder takes the next — so an abort acts on the scan that showed it;
- the **heartbeat**, which refreshes the DCS watchdog, where the plan names one;
- the **stop watch**, which turns an operator abort (signal, API) into an abort.

Any of them ending the test (an abort) or failing (an internal error) cancels the
others; then, shielded from cancellation and bounded in wall time, every moved MV goes
back to its value before the test — unless the operator has taken over, when the agent
does not write and says so (:mod:`agent.run.finish`). A completed test is then fitted
and exported.

Before anything is read the run takes its leases (each MV, the watchdog) and refuses an
MV that another unfinished run has not returned; before the first move it makes sure the
DCS watchdog is not armed by someone else (:mod:`agent.run.admission`). Then its phases,
each its own function: the gate, the design (baseline and setup), the running, and the
way back. A STOP before the running (the gate reading a slow historian) ends the run at
once, ABORTED: the reads given up, the DCS watchdog never armed, nothing written. A
return that cannot finish leaves the run RETURN_PENDING for ``stepagent recover``; a
full disk ends the test and the return goes on without the journal; a DCS restart ends
it as what it is, never as an operator takeover.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any, Protocol

import structlog

from agent.checks.gate import run_gate
from agent.dcs.client import DcsClient
from agent.errors import (
    ApprovalError,
    GuardRefusedError,
    RecordError,
    StepAgentError,
)
from agent.logs import get_logger
from agent.plan import Plan
from agent.run.admission import admit, lease_keys, plan_node
from agent.run.finish import RunOutcome, finish, reconnector
from agent.run.fits.sufficiency import Sufficiency, periods_s
from agent.run.kernel.approval import Approval, ApprovalKeys, Spend
from agent.run.kernel.guard import Guard
from agent.run.kernel.lease import Leases, LeaseTable
from agent.run.kernel.monitor import Abort, AbortCause
from agent.run.kernel.plant import plant_guard
from agent.run.kernel.state import RunState, StateMachine
from agent.run.kernel.stopswitch import abort_of, unless_stopped
from agent.run.parts.moves import Move, planned_moves
from agent.run.parts.progress import Progress
from agent.run.parts.shared import Online, Restarts, RunningTest
from agent.run.record.clock import Clock
from agent.run.record.conditions import CONDITIONS_FILE, read_tuning
from agent.run.record.journal import Journal
from agent.run.record.recorder import Recorder
from agent.run.record.rundir import RunDir
from agent.run.tasks import leaves, run_tasks
from agent.signals.plan_design import MvDesign, design_plan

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


class RunObserver(Protocol):
    """Who follows a run from outside (the service): its directory, then every state."""

    def created(self, rd: RunDir) -> None:
        """The run directory exists (before anything is read from the plant)."""
        ...

    def state_changed(self, state: RunState, reason: str) -> None:
        """The run entered ``state``."""
        ...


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
        Wall clock on a plant, :class:`~agent.run.record.clock.LockstepClock` on the simulation.
    runs
        Directory under which the run directory is created.
    keys
        The agent's approval key, which must have signed ``approval``.
    stop
        Set it to abort the test (Ctrl-C, SIGTERM, the API); before the test runs (the
        gate, the design), it ends the run at once, with nothing armed or written.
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
        # Reads of a DCS that may be slow to answer: a STOP meanwhile cuts them short, and
        # the run ends at its gate (it sees the STOP before it reads anything more).
        await unless_stopped(admit(plan, dcs, runs), stop)
        rd = RunDir.create(runs, plan, clock.now())
        if observer is not None:
            observer.created(rd)
        # alive while this runs: no other agent will "recover" it; every log line of it
        # carries its run_id (the run directory's name)
        with rd.hold(), structlog.contextvars.bound_contextvars(run_id=rd.path.name):
            return await _execute(
                plan, approval, keys, dcs, clock, rd, stop, progress, fit, observer, spend
            )


@dataclass  # not frozen: filled in as the run goes, read by its way back whatever happened
class _Reached:
    """How far a run got, for its way back: the abort or failure that ended it, the
    recorder and the running test (closed after the return), and how a complete test of
    a plan with ``stop_when`` ended (for the journal)."""

    abort: Abort | None = None
    failure: BaseException | None = None
    recorder: Recorder | None = None
    test: RunningTest | None = None
    end_facts: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class _Context:
    """What every phase of a run uses: the plan, the connection, the clock, the run
    directory, its state machine and journal, the guard and the DCS's restarts."""

    plan: Plan
    dcs: DcsClient
    clock: Clock
    rd: RunDir
    sm: StateMachine
    journal: Journal
    guard: Guard
    restarts: Restarts


@dataclass(frozen=True)
class _Design:
    """The test as designed for the MVs' values before it.

    Attributes
    ----------
    initial
        Each MV's value before the test.
    moves
        The designed writes (those of the extension too).
    baseline, duration, extended
        The baseline before the first move, the planned length of the test and how
        long it may go on in all (``duration`` when there is no extension), s from the
        run's first scan.
    online
        What the identifier needs (a plan with ``stop_when``), else ``None``.
    """

    initial: dict[str, float]
    moves: list[Move]
    baseline: float
    duration: float
    extended: float
    online: Online | None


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
    ctx = _Context(plan, dcs, clock, rd, sm, journal, guard, restarts)
    reached = _Reached()
    try:
        design = await unless_stopped(_prepare(ctx, approval, keys), stop)
        if isinstance(design, RunOutcome):
            return design
        if design is False:  # STOPped: nothing moved, nothing armed; ABORTED by finish()
            reached.abort = abort_of(stop)
        else:
            await _running(ctx, design, stop, progress, reached)
    except asyncio.CancelledError:
        reached.abort = abort_of(stop, "the run was cancelled")  # by whom, if its switch says
        raise
    except Exception as exc:  # any failure must still end in the return below
        reached.failure = leaves(exc)[0]
        if isinstance(reached.failure, RecordError):
            reached.abort = Abort(AbortCause.RECORD_FAILED, str(reached.failure))
        elif not isinstance(reached.failure, StepAgentError):
            _log.exception("internal error in the run", run=str(rd.path))
    finally:
        try:
            outcome = await finish(
                plan,
                guard,
                dcs,
                clock,
                rd,
                sm,
                reached.abort,
                reached.failure,
                fit,
                reached.recorder,
                stop,
                reached.end_facts,
            )
        finally:
            if reached.recorder is not None:
                reached.recorder.close()  # never raises
            journal.close()
            if reached.test is not None:  # after the return, which it must never hold up
                await reached.test.watcher.close()  # bounded, never raises
    if reached.failure is not None and not isinstance(reached.failure, StepAgentError):
        raise reached.failure  # a bug: the MVs are back, now show its traceback
    return outcome


async def _prepare(ctx: _Context, approval: Approval, keys: ApprovalKeys) -> _Design | RunOutcome:
    """The gate, then the design: the run ABORTED (its outcome) with nothing moved, or
    the test as designed."""
    refused = await _gate(ctx, approval, keys)
    if refused is not None:
        return refused
    return await _design(ctx, approval)


async def _gate(ctx: _Context, approval: Approval, keys: ApprovalKeys) -> RunOutcome | None:
    """The pre-test gate and the approval checked again: APPROVED, or the run ABORTED
    (its outcome returned) with nothing moved."""
    plan, dcs, clock, rd, sm = ctx.plan, ctx.dcs, ctx.clock, ctx.rd, ctx.sm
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
    return None


async def _design(ctx: _Context, approval: Approval) -> _Design | RunOutcome:
    """The baseline and the setup: ``tags.json``, the MVs' values before the test (the
    guard started), the signals designed about them and ``schedule.json``; or the run
    ABORTED (its outcome returned) when the approval would expire before the test ends."""
    plan, dcs, clock, rd, sm = ctx.plan, ctx.dcs, ctx.clock, ctx.rd, ctx.sm
    tags = plan.recorded_tags()
    meta = await _tag_meta(dcs, tags)
    rd.write_json("tags.json", meta)
    # The tuning the models will hold for, before the first move (read again at the end).
    tuning = await read_tuning(plan, dcs, clock.now())
    rd.write_json(CONDITIONS_FILE, {"start": tuning.to_dict(), "end": None})
    initial = await ctx.guard.start()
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
    _write_schedule(rd, designs, baseline, duration, extended)
    moves = planned_moves(played, initial, starts_at_s=baseline)
    online = None
    if plan.stop_when is not None:
        kinds = {mv: (sch.kind, sch.duration_s) for mv, sch in schedules.items()}
        online = Online(duration - baseline, periods_s(plan, kinds), meta)
    return _Design(initial, moves, baseline, duration, extended, online)


def _write_schedule(
    rd: RunDir, designs: list[MvDesign], baseline: float, duration: float, extended: float
) -> None:
    """``schedule.json``: each MV's designed schedule, where its 0 falls and how far it
    is played again (s)."""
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


async def _running(
    ctx: _Context,
    design: _Design,
    stop: asyncio.Event,
    progress: Callable[[Progress], None] | None,
    reached: _Reached,
) -> None:
    """RUNNING: ``data.csv`` opened and the task group run; ``reached`` told how far it got
    as it goes (a recorder or a test made is closed after the return, whatever happens
    next) and how the test ended."""
    plan, dcs, clock, rd, sm, guard = ctx.plan, ctx.dcs, ctx.clock, ctx.rd, ctx.sm, ctx.guard
    moves, duration = design.moves, design.duration
    extended, baseline = design.extended, design.baseline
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
        start=design.initial,
        server_started=started,  # how recovery tells a restart since the test began
    )
    try:
        reached.recorder = Recorder(
            rd.data,
            plan.recorded_tags(),
            trace=guard.trace,
            written=[mv.node for mv in plan.mvs],
            scan_s=plan.scan_s,
            test_starts=clock.now() + timedelta(seconds=baseline),
        )
    except OSError as exc:
        reached.abort = Abort(AbortCause.RECORD_FAILED, f"data.csv cannot be created ({exc})")
        return
    reached.test = RunningTest(
        plan,
        guard,
        dcs,
        clock,
        rd,
        moves,
        duration,
        stop,
        progress,
        ctx.restarts,
        reached.recorder,
        extended_s=extended if extended > duration else 0.0,
        online=design.online,
        journal=ctx.journal,
        initial=design.initial,
    )
    ended = await run_tasks(reached.test)
    reached.abort = ended.abort
    if ended.abort is None and plan.stop_when is not None:
        reached.end_facts = _end_facts(
            ended.sufficient, reached.test.live.verdict, extended > duration
        )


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
