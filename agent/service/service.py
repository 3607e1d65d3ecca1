"""One service instance: its database, its plans, its DCS and clock, and the runs it owns.

Every run is a task of the service's own task group (:meth:`Service.running`); nothing
is left running when it ends. A run is started only with its leases held (in the
database, across instances, and in the data directory) and an approval spent; a run
that cannot start says why at once (409 for a taken lease, 403 without an approval).
Stopping the service stops every run through its return first. On start, unfinished
runs of this instance are recovered before anything else happens.
"""

from __future__ import annotations

import asyncio
import math
import uuid
from collections.abc import AsyncIterator, Callable, Coroutine, Iterator, Sequence
from contextlib import ExitStack, asynccontextmanager, contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import partial
from pathlib import Path
from typing import Any, TypeVar

from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.dcs.client import DcsClient
from agent.errors import (
    ApprovalError,
    ConfigError,
    DcsError,
    GuardRefusedError,
    LeaseError,
    ServiceStoppingError,
    StepAgentError,
)
from agent.logs import get_logger
from agent.plan import Plan
from agent.run.kernel.approval import ApprovalKeys
from agent.run.kernel.monitor import Abort, AbortCause
from agent.run.kernel.returning import ReturnOutcome, ReturnStatus
from agent.run.kernel.stopswitch import abort_of, unless_stopped
from agent.run.record.clock import Clock
from agent.run.record.rundir import RunDir
from agent.run.record.runstate import RunState
from agent.run.recovery import recover
from agent.run.runner import RunOutcome, execute, lease_keys
from agent.service.approvals import ApprovalLimits, Taken, give_back, take
from agent.service.audit import AuditLog
from agent.service.catalog import finish_run, new_run, update_run
from agent.service.db import Database
from agent.service.discovery import Discoveries
from agent.service.gating import check_plan, gate_at_start, refuse_no_go, tag_names
from agent.service.leases import DbLeases
from agent.service.live import DbWriter, LiveRun
from agent.service.plans import PlanBook, PlanEntry
from agent.service.schedule_book import ScheduleBook, ScheduleParts
from agent.service.schema import RunRow

__all__ = ["Service"]

_log = get_logger(__name__)
T = TypeVar("T")
END_FLUSH_S = 10.0  # wall time a run's end waits for its catalog entry before it is sent, s
DcsFactory = Callable[[Plan], DcsClient]


class _Held:
    """Leases the service took for a run before it started: the run's own ``hold``
    checks it has them and takes nothing more."""

    def __init__(self, keys: Sequence[str]) -> None:
        self._keys = set(keys)

    @contextmanager
    def hold(self, keys: Sequence[str], holder: str) -> Iterator[None]:
        missing = set(keys) - self._keys
        if missing:
            raise LeaseError(f"{sorted(missing)} not held for {holder}")
        yield


@dataclass(frozen=True)
class ServiceParts:
    """What a service is made of (built by :func:`agent.service.server.serve`, or a test).

    Attributes
    ----------
    db
        The database (migrated).
    instance
        This instance's name.
    plans
        The plans it offers.
    keys
        The key that signs its approvals.
    clock
        Plant time (lockstep with an embedded simulation, else the wall clock).
    dcs
        Makes a (not yet connected) client for a plan.
    runs_dir
        Where run directories go (``DATA_DIR/runs``).
    leases
        The leases of the database and of the data directory together.
    db_leases
        The database's alone (cleared of this instance's own at start).
    approval_limits
        How far a standing approval may reach.
    """

    db: Database
    instance: str
    plans: PlanBook
    keys: ApprovalKeys
    clock: Clock
    dcs: DcsFactory
    runs_dir: Path
    leases: Any
    db_leases: DbLeases
    approval_limits: ApprovalLimits = field(default_factory=ApprovalLimits)


class Service:
    """The runs of one instance, and what the API asks of them.

    Parameters
    ----------
    parts
        Its database, plans, keys, clock, DCS and leases.
    """

    def __init__(self, parts: ServiceParts) -> None:
        self.parts = parts
        self.db = parts.db
        self.instance = parts.instance
        self.plans = parts.plans
        self.clock = parts.clock
        self.live: dict[str, LiveRun] = {}
        self.last_checks: dict[str, dict[str, Any]] = {}  # plan id -> its last gate report
        self.writer = DbWriter(parts.db)  # the runs' catalog entries alone
        self.audit = AuditLog(parts.db, parts.instance)  # bounded, a thread of its own
        #: Discoveries over the history (background jobs, threads of their own).
        self.discoveries = Discoveries(parts.runs_dir.parent / "discoveries", parts.dcs)
        self.schedules = ScheduleBook(
            ScheduleParts(
                parts.db,
                parts.instance,
                parts.plans,
                parts.keys,
                parts.clock,
                self.start_run,
                self._audit,
            )
        )
        self._tg: asyncio.TaskGroup | None = None
        #: Runs whose return did not finish: run directory -> (lease keys, kept as).
        self._pending: dict[Path, tuple[list[str], str]] = {}
        self._stopping: str | None = None  # why, once stop_all began: no run starts after

    # ------------------------------------------------------------------ lifecycle
    @asynccontextmanager
    async def running(self) -> AsyncIterator[Service]:
        """The service's task group for the ``with`` block: the catalog writer, the audit
        log's and every run. Leaving it stops every run through its return, then the
        writers (each with a bounded backlog)."""
        async with asyncio.TaskGroup() as tg:
            self._tg = tg
            writer = tg.create_task(self.writer.run(), name="catalog writer")
            audit = tg.create_task(self.audit.run(), name="audit writer")
            try:
                yield self
            finally:
                await self.stop_all("the service is stopping")
                self.discoveries.close()  # read-only: cancelled, never waited for
                self.writer.close()
                self.audit.close()
                await writer
                await audit
                self._tg = None

    def spawn(self, work: Coroutine[Any, Any, T], name: str) -> asyncio.Task[T]:
        """A task of the service's group (the API server, the simulation's clock)."""
        if self._tg is None:
            raise StepAgentError("the service is not running")
        return self._tg.create_task(work, name=name)

    async def stop_all(self, why: str) -> None:
        """Every run ended as ``service_stopped`` (each audited, by the service); returns
        once each has ended (its MVs back). From its call on no run starts; a start
        still writing its approval's spend is live already: it is refused in its
        transaction (nothing spent), or, committed, stopped before it connects."""
        if self._stopping is None:
            self._stopping = why
        while running := [live for live in self.live.values() if not live.ended.is_set()]:
            for live in running:  # a start is live from before its spend commits
                self._stop_one(live, why)
            for live in running:
                await live.ended.wait()

    def _stop_one(self, live: LiveRun, why: str) -> None:
        """``live`` stopped ``service_stopped``, unless stopped already (by an operator,
        or before)."""
        if live.stop.abort is None:
            _log.warning("stopping run", run=live.id, reason=why)
            live.stop.request(AbortCause.SERVICE_STOPPED, why)
            self._audit("service", f"stop run {live.id}", f"{why}: service_stopped")

    def _audit(self, user: str, action: str, detail: str) -> None:
        """An audit row of the service's own (not an API request's), queued in the audit
        log (not the catalog writer: no run's end waits behind it)."""
        self.audit.put(user, action, 0, detail)  # 0: not an HTTP answer, the service acted

    # ------------------------------------------------------------------ runs
    async def start_run(
        self,
        plan_id: str,
        by: str,
        *,
        trigger: str = "manual",
        approval_id: int | None = None,
    ) -> str:
        """Take the leases, spend an approval and start a run of ``plan_id``.

        Returns
        -------
        str
            The run's id.

        Raises
        ------
        UnknownPlanError
            No such plan here.
        ConfigError
            The plan file is not valid.
        LeaseError
            An MV or the watchdog is held by another run (of any instance).
        ApprovalError
            No valid approval (none spent then).
        ServiceStoppingError
            The service is stopping (nothing taken).
        GateRefusedError
            A manual start after a NO-GO check (nothing taken); never a schedule's fire
            (unattended, nothing would check again: its run's gate at the start decides).
        """
        if self._tg is None:
            raise StepAgentError("the service is not running")
        self._refuse_if_stopping()
        entry = self.plans.get(plan_id)
        plan = entry.valid()
        if trigger == "manual":  # a schedule's run checks afresh at its start instead
            refuse_no_go(plan_id, self.last_checks.get(plan_id))  # before lease, approval
        return await self._start(entry, plan, by, trigger, approval_id)

    def _refuse_if_stopping(self) -> None:
        if self._stopping is not None:
            raise ServiceStoppingError(f"no run starts now: {self._stopping}")

    async def _start(
        self, entry: PlanEntry, plan: Plan, by: str, trigger: str, approval_id: int | None
    ) -> str:
        """:meth:`start_run` past its checks: the leases, the spend and the catalog entry
        (refused in its transaction when the service began to stop), then the run. The
        run is live before its entry is written, so that a STOP of it, or stop_all, finds
        it as soon as its entry can be read (a STOP then ends it before it connects)."""
        plan_id = entry.id
        run_id = uuid.uuid4().hex
        self._release_recovered()
        held = ExitStack()
        try:
            held.enter_context(self.parts.leases.hold(lease_keys(plan), f"run {run_id[:8]}"))
        except LeaseError as exc:
            raise tag_names(plan, exc) from None
        live = LiveRun(run_id, plan_id, self.writer)
        self.live[run_id] = live
        try:

            def begin(session: Session) -> Taken:
                taken = take(
                    session,
                    entry,
                    self.parts.keys,
                    instance=self.instance,
                    run_id=run_id,
                    now=self.clock.now(),
                    duration_s=plan.longest_duration_s(),
                    approval_id=approval_id,
                )
                new_run(
                    session, run_id, instance=self.instance, plan=plan_id, trigger=trigger, by=by
                )
                self._refuse_if_stopping()  # rolled back: nothing spent, no entry
                return taken

            taken = await self.db.run(begin)
            tg = self._tg  # still open: stop_all, before it closes, waits for this live run
            if tg is None:
                raise StepAgentError("the service is not running")
        except BaseException as exc:
            held.close()
            self.live.pop(run_id, None)
            live.finish({"state": "FAILED", "reason": f"not started: {exc}"})  # no entry
            raise
        tg.create_task(self._run(live, plan, taken, held), name=f"run {run_id[:8]}")
        _log.info("run started", run=run_id, plan=plan_id, by=by, trigger=trigger)
        return run_id

    async def _run(self, live: LiveRun, plan: Plan, taken: Taken, held: ExitStack) -> None:
        """One run, from the connection to its catalog entry; a failure of it never
        reaches the service's other runs."""
        summary: dict[str, Any] = {}
        began = False  # execute called: from then on the run may have read or moved
        try:
            dcs = self.parts.dcs(plan)
            try:
                outcome = None
                if await unless_stopped(dcs.connect(), live.stop) is not False:
                    began = True
                    outcome = await execute(
                        plan,
                        taken.approval,
                        dcs,
                        self.clock,
                        self.parts.runs_dir,
                        keys=self.parts.keys,
                        stop=live.stop,
                        progress=live.progress,
                        leases=_Held(lease_keys(plan)),
                        observer=_Observer(live, partial(self._gate_at_start, live.plan)),
                        spend=taken.spend,
                    )
            finally:
                await dcs.close()  # nothing to close when it never connected
            if outcome is None:  # stopped while it connected: nothing read, nothing moved
                summary = _stopped_unconnected(abort_of(live.stop), plan)
                self.writer.put(lambda s: _ended_unconnected(s, live.id, summary))
                return
            self.writer.put(lambda s: finish_run(s, live.id, outcome, plan))
            summary = _summary(outcome)
            if outcome.state is RunState.RETURN_PENDING:
                try:
                    self._hold_pending(outcome.run_dir.path, plan, held_by=f"run {live.id[:8]}")
                except Exception:  # the run's own end stands; only the cross-check is lost
                    _log.exception("leases of a pending return not kept", run=live.id)
        except StepAgentError as exc:
            state = "ABORTED" if isinstance(exc, GuardRefusedError) else "FAILED"
            summary = {"state": state, "reason": str(exc)}
            self._ended(live.id, state, str(exc))
        except Exception as exc:  # a bug in one run must not end the service's others
            _log.exception("run failed", run=live.id)
            summary = {"state": "FAILED", "reason": f"{type(exc).__name__}: {exc}"}
            self._ended(live.id, "FAILED", summary["reason"])
        finally:
            held.close()
            if not began:  # never connected: nothing read or moved, no record of the spend
                self.writer.put(lambda s: _given_back(s, live.id))
            await self._end(live, summary)

    async def _end(self, live: LiveRun, summary: dict[str, Any]) -> None:
        """A run's end: to its catalog entry, then its streams, then no longer live.

        The catalog says how it ended before the stream does, and before the run stops
        being live: a reader that finds it not live reads the final entry. A database
        that does not answer within :data:`END_FLUSH_S` holds neither the streams nor
        the service's stop: the end is sent then, and the run stays live (read as it
        ended, from memory) until its entry is written. (Not gated on
        Task.cancelling(): Python 3.11 leaves that count raised after the test's task
        group ends on a child's abort.)
        """
        flushed = asyncio.ensure_future(self.writer.flush())
        try:
            try:
                await asyncio.wait({flushed}, timeout=END_FLUSH_S)
            finally:
                live.finish(summary)
            if not flushed.done():
                _log.warning("run's end sent before its catalog entry", run=live.id)
            await flushed
        finally:
            flushed.cancel()
            self.live.pop(live.id, None)

    def _ended(self, run_id: str, state: str, reason: str) -> None:
        now = datetime.now(UTC)
        self.writer.put(lambda s: update_run(s, run_id, state=state, reason=reason, ended_at=now))

    def stop_run(self, run_id: str, by: str) -> bool:
        """An operator abort of one run by ``by`` (through its return; its journal and
        catalog entry say who); False when it is not live, or has ended."""
        live = self.live.get(run_id)
        if live is None or live.end is not None:  # ended (its entry maybe not yet written)
            return False
        live.stop.request(AbortCause.OPERATOR_ABORT, f"STOP by {by}")
        return True

    # ------------------------------------------------------------------ the gate
    async def check(self, plan_id: str) -> dict[str, Any]:
        """The pre-test gate of a plan, as ``stepagent check --json`` prints it (or
        UNAVAILABLE: :func:`~agent.service.gating.check_plan`)."""
        plan = self.plans.get(plan_id).valid()
        async with self.parts.dcs(plan) as dcs:
            result = await check_plan(plan, dcs, self.clock)
        self.last_checks[plan_id] = result
        return result

    def _gate_at_start(self, plan_id: str, rd: RunDir) -> None:
        """The gate a run of ``plan_id`` ran at its start: the plan's last check now."""
        report = gate_at_start(rd, self.clock.now())
        if report is not None:
            self.last_checks[plan_id] = report

    # ------------------------------------------------------------------ pending returns
    def _hold_pending(self, run_dir: Path, plan: Plan, *, held_by: str | None = None) -> None:
        """A run's MVs may still be where its test left them: its database leases stay
        held (every instance is refused its MVs) until it is recovered. ``held_by``: the
        run's own holder, whose leases are kept in place (a return that did not finish);
        ``None``: taken afresh (a run left unrecovered on start, its leases cleared). The
        file leases are not held, so that ``stepagent recover`` here can take it up."""
        keys = lease_keys(plan)
        kept = f"run {run_dir.name}, its return pending (stepagent recover)"
        if held_by is not None:
            self.parts.db_leases.keep(keys, held_by, kept)
        else:
            try:
                self.parts.db_leases.take(keys, kept)
            except LeaseError as exc:  # held already, by whoever: refused to others anyway
                _log.warning("leases of a run not taken", run_dir=str(run_dir), why=str(exc))
                return
        self._pending[run_dir] = (keys, kept)
        _log.warning("leases held: the run's return did not finish", run_dir=str(run_dir))

    def _release_recovered(self) -> None:
        """Give back the leases of pending returns that have since been recovered (the
        run directory's journal now ends in a final state)."""
        for path, (keys, kept) in list(self._pending.items()):
            try:
                recovered = RunDir(path).finished()
            except StepAgentError:  # its journal cannot be read now: keep them
                continue
            if recovered:
                self.parts.db_leases.release(keys, kept)
                del self._pending[path]
                _log.info("leases of a recovered run released", run_dir=str(path))

    # ------------------------------------------------------------------ recovery
    async def recover_unfinished(self) -> list[str]:
        """Take up this instance's runs that did not finish (before anything else on
        start): each walked back under the same rules as ``stepagent recover``."""
        cleared = self.parts.db_leases.clear_own()
        if cleared:
            _log.warning("leases of this instance's previous process cleared", count=cleared)
        lines: list[str] = []
        scan = RunDir.scan(self.parts.runs_dir)
        for rd, why in scan.unreadable:
            rd.set_aside(f"unreadable: {why}")
            lines.append(f"set aside {rd.path.name}: {why}")
        for rd in scan.unfinished:
            lines.append(await self._recover_one(rd))
        return lines

    async def _recover_one(self, rd: RunDir) -> str:
        try:
            plan = self.plans.for_plan(rd.plan())
            async with self.parts.dcs(plan) as dcs:
                rec = await recover(rd, dcs, self.clock, self.parts.keys, leases=self.parts.leases)
        except (ApprovalError, ConfigError) as exc:
            rd.set_aside(f"not recovered: {exc}")
            return f"set aside {rd.path.name}: {exc}"
        except LeaseError as exc:
            return f"left for later {rd.path.name}: {exc}"
        except DcsError as exc:
            # Not walked back: its MVs stay refused to every instance, as after a return
            # that did not finish, until it is recovered.
            self._hold_pending(rd.path, plan)
            return f"left for later {rd.path.name}: {exc}"
        if rec.state is RunState.RETURN_PENDING:
            self._hold_pending(rd.path, plan)
        path = str(rd.path)

        def note(session: Session) -> None:
            row = session.scalar(select(RunRow).where(RunRow.run_dir == path))
            if row is not None:
                row.state, row.reason = rec.state.value, "recovered on start"
                row.returns = [r.to_dict() for r in rec.returns]
                row.ended_at = datetime.now(UTC)

        await self.db.run(note)
        return f"recovered {rd.path.name}: {rec.state}"


class _Observer:
    """The runner's observer for a live run; ``gated``, once, with its run directory
    when the run leaves its gate (APPROVED, or ABORTED by it)."""

    def __init__(self, live: LiveRun, gated: Callable[[RunDir], None]) -> None:
        self._live, self._gated = live, gated
        self._rd: RunDir | None = None

    def created(self, rd: RunDir) -> None:
        self._rd = rd
        self._live.created(rd)

    def state_changed(self, state: Any, reason: str) -> None:
        if self._rd is not None and state in (RunState.APPROVED, RunState.ABORTED):
            self._gated(self._rd)
            self._rd = None
        self._live.state_changed(state, reason)


def _stopped_unconnected(abort: Abort, plan: Plan) -> dict[str, Any]:
    """The end of a run stopped before it connected: ABORTED, each MV unmoved, as a run
    stopped in its gate says them (nothing was read or moved)."""
    why = "not moved: the run was stopped before it connected"
    unmoved = [
        ReturnOutcome(mv.node, ReturnStatus.UNMOVED, math.nan, math.nan, f"{mv.node} {why}")
        for mv in plan.mvs
    ]
    return {
        "state": RunState.ABORTED.value,
        "reason": abort.message,
        "cause": abort.cause.value,
        "returns": [r.to_dict() for r in unmoved],
    }


def _given_back(session: Session, run_id: str) -> None:
    """The approval's run spent by ``run_id``, which never connected, given back."""
    approval = give_back(session, run_id)
    if approval is not None:
        _log.info("approval's run given back: never connected", run=run_id, approval=approval)


def _ended_unconnected(session: Session, run_id: str, summary: dict[str, Any]) -> None:
    """A run stopped before it connected, into its catalog entry (it has no directory)."""
    update_run(session, run_id, **summary, ended_at=datetime.now(UTC))


def _summary(outcome: RunOutcome) -> dict[str, Any]:
    return {
        "state": outcome.state.value,
        "reason": outcome.reason,
        "cause": outcome.abort.cause.value if outcome.abort else None,
        "returns": [r.to_dict() for r in outcome.returns],
    }
