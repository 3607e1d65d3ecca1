"""Approvals in the service: signed as the CLI's are, with the authenticated user as the
approver (never a free-text field), and kept in the database.

A **manual** approval covers one test started by hand before it expires; a **standing**
approval covers scheduled tests between two dates, at most ``max_runs`` of them. Either
binds the plan file's SHA-256, the plan's content hash, its MV and CV limits and its
longest test, and signs when it was signed (``approved_at``), when it begins and ends,
and how many runs it covers; a plan file changed since voids it. A standing approval
lasts at most :class:`ApprovalLimits` ``max_days`` (31 by default), begins no later than
that from its signing, and covers at most ``max_runs`` runs (100).

Each run spends one with a signed record (run ``n`` of ``max_runs``, the same key),
written in the same transaction as the run's catalog entry, one row per ``n``: two
triggers never spend the same run of one approval, and what counts is the signed
records, not the ``runs_used`` column (a copy for listing), so editing it revives
nothing. A run that ends before it connected (stopped while connecting, or the DCS not
reached) touched nothing: the service gives its run back (:func:`give_back`). An
approval signed before runs were signed (no ``max_runs`` in its signature) is refused:
approve the plan again.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from agent.errors import ApprovalError
from agent.run.kernel.approval import Approval, ApprovalKeys, Spend, approve
from agent.service.plans import PlanEntry
from agent.service.schema import ApprovalRow, SpendRow

__all__ = [
    "ApprovalLimits",
    "Taken",
    "approval_dict",
    "give_back",
    "grant",
    "runs_left",
    "take",
]


@dataclass(frozen=True)
class ApprovalLimits:
    """How far a standing approval may reach (``STEPAGENT_STANDING_MAX_DAYS`` and
    ``STEPAGENT_STANDING_MAX_RUNS``).

    Attributes
    ----------
    max_days
        Its longest span, from ``from`` to ``until``, and how far ahead of its signing
        it may begin, days.
    max_runs
        The most runs it may cover.
    """

    max_days: float = 31.0
    max_runs: int = 100


@dataclass(frozen=True)
class Taken:
    """An approval spent for one run, and the signed record of it.

    Attributes
    ----------
    approval
        The signed approval.
    spend
        The signed record of this run's use of it.
    """

    approval: Approval
    spend: Spend


def grant(
    session: Session,
    entry: PlanEntry,
    by: str,
    keys: ApprovalKeys,
    *,
    instance: str,
    now: datetime,
    valid_until: datetime,
    valid_from: datetime | None = None,
    max_runs: int = 1,
    standing: bool = False,
    limits: ApprovalLimits | None = None,
) -> ApprovalRow:
    """Sign (at ``now``) and keep an approval of ``entry`` by the authenticated ``by``.

    Raises
    ------
    ApprovalError
        When the plan is not valid, the dates are out of order, ``max_runs`` < 1, or a
        standing approval reaches past ``limits``.
    """
    if entry.plan is None:
        raise ApprovalError(f"plan {entry.id} is not valid: {entry.error}")
    if by != by.strip() or not by:
        raise ApprovalError(f"user {by!r} cannot sign: a name with spaces around it")
    start = valid_from or now
    if not start < valid_until:
        raise ApprovalError("an approval must end after it begins")
    if max_runs < 1:
        raise ApprovalError(f"max_runs must be at least 1, not {max_runs}")
    if standing:
        _within(limits or ApprovalLimits(), now, start, valid_until, max_runs)
    signed = approve(
        entry.plan,
        by,
        keys,
        now=now,
        valid_from=start,
        valid_for_s=(valid_until - start).total_seconds(),
        plan_file_sha256=entry.file_sha256,
        max_runs=max_runs,
    )
    row = ApprovalRow(
        instance=instance,
        plan=entry.id,
        kind="standing" if standing else "manual",
        approved_by=by,
        valid_from=start,
        valid_until=valid_until,
        max_runs=max_runs,
        runs_used=0,
        doc=signed.to_dict(),
        created_at=datetime.now(UTC),
    )
    session.add(row)
    session.flush()
    return row


def _within(
    limits: ApprovalLimits, now: datetime, start: datetime, until: datetime, max_runs: int
) -> None:
    reach = timedelta(days=limits.max_days)
    days = f"{limits.max_days:g} days (STEPAGENT_STANDING_MAX_DAYS)"
    if until - start > reach:
        raise ApprovalError(
            f"a standing approval may last at most {days}, not "
            f"{(until - start).total_seconds() / 86400.0:.6g} days"
        )
    if start - now > reach:
        raise ApprovalError(
            f"a standing approval may begin at most {days} after it is signed, not on "
            f"{start.isoformat()}"
        )
    if max_runs > limits.max_runs:
        raise ApprovalError(
            f"a standing approval may cover at most {limits.max_runs} runs "
            f"(STEPAGENT_STANDING_MAX_RUNS), not {max_runs}"
        )


def take(
    session: Session,
    entry: PlanEntry,
    keys: ApprovalKeys,
    *,
    instance: str,
    run_id: str,
    now: datetime,
    duration_s: float,
    approval_id: int | None = None,
) -> Taken:
    """Spend one run of an approval of ``entry`` valid now and to the test's end: the
    given standing one, or the newest manual one with a run left. The signed record of
    the spend is added to the session.

    Raises
    ------
    ApprovalError
        When none is valid (none, expired, spent, another plan file, not genuine, or a
        spend record of it that does not verify).
    """
    query = select(ApprovalRow).where(
        ApprovalRow.instance == instance, ApprovalRow.plan == entry.id
    )
    if approval_id is not None:
        query = query.where(ApprovalRow.id == approval_id, ApprovalRow.kind == "standing")
    else:
        query = query.where(ApprovalRow.kind == "manual")
    ends = now + timedelta(seconds=duration_s)
    problems: list[str] = []
    for row in session.scalars(query.order_by(ApprovalRow.id.desc())):
        signed = Approval.from_dict(row.doc)
        if signed.plan_file_sha256 != entry.file_sha256:
            problems.append(f"approval {row.id} was for another version of the plan file")
            continue
        assert entry.plan is not None  # an approval exists only for a valid plan
        signed.check_genuine(entry.plan, keys)
        if signed.max_runs is None:
            problems.append(
                f"approval {row.id} was signed before its runs were counted under "
                "signature: approve the plan again"
            )
            continue
        used = _used(row, signed, keys)
        if used >= signed.max_runs:
            problems.append(f"approval {row.id} is spent ({used} of {signed.max_runs} runs)")
            continue
        if not signed.begins_at <= now or ends > signed.expires_at:
            problems.append(
                f"approval {row.id} does not cover {now.isoformat()} .. {ends.isoformat()}"
            )
            continue
        spend = signed.spend(keys, run_id, used + 1, now)
        session.add(
            SpendRow(approval_id=row.id, n=spend.n, run_id=run_id, at=now, doc=spend.to_dict())
        )
        row.runs_used = spend.n
        session.flush()  # a second start spending the same run of it fails here
        return Taken(signed, spend)
    why = "; ".join(problems[:3]) or "there is none"
    raise ApprovalError(f"no valid approval of plan {entry.id}: {why}")


def give_back(session: Session, run_id: str) -> int | None:
    """The run of an approval spent by ``run_id`` given back: its spend record deleted,
    the approval's ``runs_used`` copy set again. Only for a run that never connected
    (nothing read or moved, no run directory holding the record): the service's own
    decision, never an API's. Returns the approval's id (``None``: no spend by it).

    Counting stays on the safe side: when a later run's record is above this one's, the
    count stays at that record's ``n`` (this run is not given back, nothing is revived).
    """
    spent = session.scalar(select(SpendRow).where(SpendRow.run_id == run_id))
    if spent is None:
        return None
    approval_id = spent.approval_id
    session.delete(spent)
    session.flush()
    row = session.get(ApprovalRow, approval_id)
    if row is not None:
        highest = session.scalar(
            select(func.max(SpendRow.n)).where(SpendRow.approval_id == approval_id)
        )
        row.runs_used = highest or 0
    return approval_id


def _used(row: ApprovalRow, signed: Approval, keys: ApprovalKeys) -> int:
    """How many runs of the approval are spent: the highest signed record's ``n`` (a
    record that does not verify refuses the approval: someone wrote it by hand)."""
    used = 0
    for spend_row in row.spends:
        spend = Spend.from_dict(spend_row.doc)
        spend.check(signed, keys)
        if spend.n != spend_row.n:
            raise ApprovalError(f"approval {row.id}: its spend record {spend_row.n} was altered")
        used = max(used, spend.n)
    return used


def runs_left(row: ApprovalRow, keys: ApprovalKeys) -> int:
    """How many runs an approval has left, by its signature and its signed records (0
    for one that does not count its runs under signature)."""
    signed = Approval.from_dict(row.doc)
    if signed.max_runs is None:
        return 0
    return signed.max_runs - _used(row, signed, keys)


def approval_dict(row: ApprovalRow) -> dict[str, Any]:
    """The API's view of an approval (its runs as counted by the signed records)."""
    signed = Approval.from_dict(row.doc)
    return {
        "id": row.id,
        "plan": row.plan,
        "kind": row.kind,
        "approved_by": signed.approved_by,
        "approved_at": signed.approved_at.astimezone(UTC).isoformat(),
        "from": signed.begins_at.astimezone(UTC).isoformat(),
        "until": signed.expires_at.astimezone(UTC).isoformat(),
        "max_runs": signed.max_runs,
        "runs_used": max((s.n for s in row.spends), default=0),
        "plan_sha256": signed.plan_sha256,
        "plan_file_sha256": signed.plan_file_sha256,
    }
