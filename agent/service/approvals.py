"""Approvals in the service: signed as the CLI's are, with the authenticated user as the
approver (never a free-text field), and kept in the database.

A **manual** approval covers one test started by hand before it expires; a **standing**
approval covers scheduled tests between two dates, at most ``max_runs`` of them. Either
binds the plan file's SHA-256, the plan's content hash, its MV and CV limits and its
longest test; a plan file changed since voids it. Taking one for a run counts the run in
the same transaction, so two triggers never spend one approval twice.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.errors import ApprovalError
from agent.run.approval import Approval, ApprovalKeys, approve
from agent.service.plans import PlanEntry
from agent.service.schema import ApprovalRow, as_utc

__all__ = ["approval_dict", "grant", "take"]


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
) -> ApprovalRow:
    """Sign and keep an approval of ``entry`` by the authenticated ``by``.

    Raises
    ------
    ApprovalError
        When the plan is not valid, the dates are out of order, or ``max_runs`` < 1.
    """
    if entry.plan is None:
        raise ApprovalError(f"plan {entry.id} is not valid: {entry.error}")
    start = valid_from or now
    if not start < valid_until:
        raise ApprovalError("an approval must end after it begins")
    if max_runs < 1:
        raise ApprovalError(f"max_runs must be at least 1, not {max_runs}")
    signed = approve(
        entry.plan,
        by,
        keys,
        now=start,
        valid_for_s=(valid_until - start).total_seconds(),
        plan_file_sha256=entry.file_sha256,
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


def take(
    session: Session,
    entry: PlanEntry,
    keys: ApprovalKeys,
    *,
    instance: str,
    now: datetime,
    duration_s: float,
    approval_id: int | None = None,
) -> Approval:
    """Spend one run of an approval of ``entry`` valid now and to the test's end: the
    given standing one, or the newest manual one with a run left.

    Raises
    ------
    ApprovalError
        When none is valid (none, expired, spent, another plan file, not genuine).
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
        if row.runs_used >= row.max_runs:
            problems.append(f"approval {row.id} is spent")
            continue
        if not as_utc(row.valid_from) <= now or ends > as_utc(row.valid_until):
            problems.append(
                f"approval {row.id} does not cover {now.isoformat()} .. {ends.isoformat()}"
            )
            continue
        signed = Approval.from_dict(row.doc)
        if signed.plan_file_sha256 != entry.file_sha256:
            problems.append(f"approval {row.id} was for another version of the plan file")
            continue
        assert entry.plan is not None  # an approval exists only for a valid plan
        signed.check_genuine(entry.plan, keys)
        row.runs_used += 1
        return signed
    why = "; ".join(problems[:3]) or "there is none"
    raise ApprovalError(f"no valid approval of plan {entry.id}: {why}")


def approval_dict(row: ApprovalRow) -> dict[str, Any]:
    """The API's view of an approval."""
    return {
        "id": row.id,
        "plan": row.plan,
        "kind": row.kind,
        "approved_by": row.approved_by,
        "from": as_utc(row.valid_from).isoformat(),
        "until": as_utc(row.valid_until).isoformat(),
        "max_runs": row.max_runs,
        "runs_used": row.runs_used,
        "plan_sha256": row.doc.get("plan_sha256"),
        "plan_file_sha256": row.doc.get("plan_file_sha256"),
    }
