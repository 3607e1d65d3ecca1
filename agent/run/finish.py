"""RETURNING and after: every moved MV back (shielded from cancellation, bounded in wall
time, ``data.csv`` going on through it), the run's final state from what the return
achieved, the settle after a complete test, and its fit. A return that cannot finish
leaves the run RETURN_PENDING for ``stepagent recover``; a complete test stopped before
its fit is DONE with its data.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

from agent.dcs.client import DcsClient
from agent.errors import GuardRefusedError, StepAgentError
from agent.logs import get_logger
from agent.plan import Plan
from agent.run.kernel.guard import Guard
from agent.run.kernel.monitor import Abort, AbortCause
from agent.run.kernel.returning import (
    CvWatch,
    ReturnOutcome,
    ReturnReport,
    ReturnStatus,
    return_and_release,
)
from agent.run.kernel.state import RunState, StateMachine
from agent.run.record.clock import Clock
from agent.run.record.conditions import CONDITIONS_FILE, read_tuning
from agent.run.record.recorder import Recorder
from agent.run.record.rundir import RunDir
from agent.run.record.shield import shielded, timed_out
from agent.run.record.tail import record_after, record_while

__all__ = ["RETURN_BACKSTOP_S", "RunOutcome", "finish", "reconnector"]

_log = get_logger(__name__)
RETURN_BACKSTOP_S = 30.0  # wall time past return_timeout_s before the walk is cut, s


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


async def finish(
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
        # armed by another agent) or STOPped before the test is ABORTED, an agent failure
        # FAILED; each MV is said unmoved, as a return that found it so says.
        reason = abort.message if abort else "ended before any write"
        refused = isinstance(failure, GuardRefusedError) or failure is None
        final = RunState.ABORTED if refused else RunState.FAILED
        unmoved = tuple(_unmoved(guard, mv.node) for mv in plan.mvs)
        said: dict[str, Any] = {"returns": [r.to_dict() for r in unmoved]}
        if abort is not None:  # a STOP before the running, say
            said["cause"] = abort.cause.value
        sm.to(final, reason, best_effort=True, **said)
        return RunOutcome(rd, sm.state, sm.reason, abort, unmoved)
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
            await _tuning_at_end(plan, dcs, clock, rd)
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


async def _tuning_at_end(plan: Plan, dcs: DcsClient, clock: Clock, rd: RunDir) -> None:
    """The tuning read again at the end of the test (after the return, which it never
    holds up), beside the start's in ``conditions.json``: the fit says which changed."""
    if not (rd.path / CONDITIONS_FILE).is_file():
        return
    end = await read_tuning(plan, dcs, clock.now())
    try:
        held = rd.read_json(CONDITIONS_FILE)
        rd.write_json(CONDITIONS_FILE, {**held, "end": end.to_dict()})
    except StepAgentError as exc:  # the models then say the tuning was not checked
        _log.warning("the tuning at the end not kept", error=str(exc))


def _unmoved(guard: Guard, node: str) -> ReturnOutcome:
    """An MV the run ended before moving: its value before the test and the last seen
    (NaN when the run had not read them yet)."""
    initial = guard.initial.get(node, math.nan)
    last = guard.last.get(node, initial)
    where = f" (at {initial:g})" if math.isfinite(initial) else ""
    msg = f"{node} not moved{where}: the run ended before the test"
    return ReturnOutcome(node, ReturnStatus.UNMOVED, initial, last, msg)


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
    from agent.run.fits.fitting import fit_run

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
    n = len(models["models"])
    sm.to(RunState.DONE, f"{n} model{'' if n == 1 else 's'} written", best_effort=True)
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
