"""The operator's approval of a plan: who, when, until when, and for exactly which plan.

A run starts only with an approval whose hash matches the plan's content: any change to
the plan (a limit, a signal, a tag) voids it. Stored as ``approval.json`` in the run
directory, beside the plan it approves.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from agent.errors import GuardRefusedError
from agent.plan import Plan

__all__ = ["Approval", "approve", "plan_hash"]


def plan_hash(plan: Plan) -> str:
    """SHA-256 of the plan's validated content (canonical JSON, keys sorted)."""
    text = json.dumps(plan.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class Approval:
    """One approval.

    Attributes
    ----------
    approved_by
        The operator's name.
    approved_at, expires_at
        UTC times.
    plan_name
        The plan's name, for people.
    plan_sha256
        Hash of the plan's content (:func:`plan_hash`).
    """

    approved_by: str
    approved_at: datetime
    expires_at: datetime
    plan_name: str
    plan_sha256: str

    def check(self, plan: Plan, now: datetime) -> None:
        """Refuse a plan this approval does not cover.

        Raises
        ------
        GuardRefusedError
            When the plan changed since it was approved, or the approval expired.
        """
        if plan_hash(plan) != self.plan_sha256:
            raise GuardRefusedError(
                f"plan {plan.name!r} changed after {self.approved_by} approved it: approve it again"
            )
        if now >= self.expires_at:
            raise GuardRefusedError(
                f"the approval of {plan.name!r} by {self.approved_by} expired at "
                f"{self.expires_at.isoformat()}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON (ISO times)."""
        d = asdict(self)
        d["approved_at"] = self.approved_at.isoformat()
        d["expires_at"] = self.expires_at.isoformat()
        return d

    def save(self, path: Path) -> None:
        """Write ``approval.json``."""
        path.write_text(json.dumps(self.to_dict(), indent=2), encoding="utf-8")

    @classmethod
    def load(cls, path: Path) -> Approval:
        """Read ``approval.json``."""
        d = json.loads(path.read_text(encoding="utf-8"))
        return cls(
            d["approved_by"],
            datetime.fromisoformat(d["approved_at"]),
            datetime.fromisoformat(d["expires_at"]),
            d["plan_name"],
            d["plan_sha256"],
        )


def approve(
    plan: Plan, by: str, now: datetime | None = None, valid_for_s: float = 8 * 3600.0
) -> Approval:
    """An approval of ``plan`` by ``by``, valid for ``valid_for_s`` seconds from ``now``.

    Raises
    ------
    GuardRefusedError
        When no name is given (an approval must say who).
    """
    if not by.strip():
        raise GuardRefusedError("an approval needs the approver's name")
    t = now or datetime.now(UTC)
    return Approval(by.strip(), t, t + timedelta(seconds=valid_for_s), plan.name, plan_hash(plan))
