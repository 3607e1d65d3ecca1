"""The operator's approval of a plan: who, until when, and exactly what — signed.

An approval binds the plan's content hash (and the plan file's SHA-256 when it came from
a file), every MV's node, limits and maximum move, every CV's limits, the longest test,
the approver's name and the time it expires, and is signed with the agent's Ed25519 key
(:class:`ApprovalKeys`, created 0600 in ``DATA_DIR/keys``). A run starts only with an
approval whose signature verifies, whose plan hash and limits are the plan's, and which
lasts to the test's planned end: any change to the plan — one limit — voids it, and so
does any change to the approval itself.

``stepagent approve PLAN --as NAME`` writes one into ``DATA_DIR/approvals``;
``stepagent run PLAN`` finds it there by the plan file's SHA-256 and verifies it. A copy
goes into each run directory, where recovery checks it again before it writes anything.

The name is the operator's word as typed; the service ties it to an authenticated user.
The service's approvals also sign when they begin (``valid_from``) and how many runs
they cover (``max_runs``); each run spends one with a :class:`Spend` record signed by
the same key (run ``n`` of ``max_runs``), kept with the approval and in the run
directory, so a run count edited where approvals are stored revives nothing.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from agent.errors import ApprovalError
from agent.plan import Plan
from agent.run.kernel.envelope import Envelope
from agent.run.kernel.keys import ApprovalKeys, content_hash, file_sha256, plan_hash
from agent.run.record.durable import write_atomic

__all__ = [
    "Approval",
    "ApprovalKeys",
    "ApprovalStore",
    "Envelope",
    "Spend",
    "approve",
    "content_hash",
    "file_sha256",
    "plan_hash",
]


@dataclass(frozen=True)
class Approval:
    """One signed approval.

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
    plan_file_sha256
        SHA-256 of the plan file's bytes, when the plan came from a file.
    envelope
        The limits approved.
    key_id
        Which key signed it.
    signature
        Ed25519 signature (base64) of every other field.
    valid_from
        When it begins, UTC (``None``: when it was signed).
    max_runs
        How many runs it covers, each spent with a signed :class:`Spend` (``None``: an
        approval of ``stepagent approve``, good for any run until it expires).
    """

    approved_by: str
    approved_at: datetime
    expires_at: datetime
    plan_name: str
    plan_sha256: str
    plan_file_sha256: str | None
    envelope: Envelope
    key_id: str
    signature: str
    valid_from: datetime | None = None
    max_runs: int | None = None

    @property
    def begins_at(self) -> datetime:
        """When it begins, UTC."""
        return self.valid_from or self.approved_at

    def _payload(self) -> bytes:
        d = self.to_dict()
        del d["signature"]
        return json.dumps(d, sort_keys=True, separators=(",", ":")).encode()

    def digest(self) -> str:
        """SHA-256 of the signed approval (what a :class:`Spend` names)."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def spend(self, keys: ApprovalKeys, run_id: str, n: int, now: datetime) -> Spend:
        """The signed record of run ``n`` (from 1) of this approval, by run ``run_id``.

        Raises
        ------
        ApprovalError
            When the approval does not count runs, or ``n`` is not one of its runs.
        """
        if self.max_runs is None:
            raise ApprovalError("an approval of any number of runs has no spend records")
        if not 1 <= n <= self.max_runs:
            raise ApprovalError(
                f"the approval by {self.approved_by} covers {self.max_runs} run(s): all are spent"
            )
        unsigned = Spend(self.digest(), run_id, n, now, keys.key_id, "")
        return replace(unsigned, signature=keys.sign(unsigned._payload()))

    def check(self, plan: Plan, keys: ApprovalKeys, now: datetime) -> None:
        """Refuse a plan this approval does not cover.

        Raises
        ------
        ApprovalError
            When the signature does not verify, the plan or its limits changed since it
            was approved, or the approval expired.
        """
        self.check_genuine(plan, keys)
        if now >= self.expires_at:
            raise ApprovalError(
                f"the approval of {plan.name!r} by {self.approved_by} expired at "
                f"{self.expires_at.isoformat()}"
            )
        # Only a signed start is a start: one without (``stepagent approve``) is valid up to
        # its expiry from whenever the run's clock stands (a lockstep simulation's plant
        # time is not the wall time it was signed at).
        if self.valid_from is not None and now < self.valid_from:
            raise ApprovalError(
                f"the approval of {plan.name!r} by {self.approved_by} begins at "
                f"{self.begins_at.isoformat()}"
            )

    def check_genuine(
        self, plan: Plan, keys: ApprovalKeys, *, content: Mapping[str, Any] | None = None
    ) -> None:
        """The approval is this agent's, unaltered, for exactly this plan (expired or not).

        Parameters
        ----------
        plan
            The plan (its envelope is compared).
        keys
            This agent's keys.
        content
            The plan as it was dumped when approved (a run directory's ``plan.json``):
            its hash is compared instead of the re-parsed plan's. A plan gains fields
            with defaults as the agent grows; re-dumped, a run left by the previous
            version would hash otherwise, and recovery would refuse to return its MVs.

        Raises
        ------
        ApprovalError
            When it is not.
        """
        if self.key_id != keys.key_id or not keys.verifies(self._payload(), self.signature):
            raise ApprovalError(
                f"the approval of {self.plan_name!r} does not verify: altered, or signed by "
                "another agent's key"
            )
        digest = content_hash(content) if content is not None else plan_hash(plan)
        if digest != self.plan_sha256 or Envelope.of(plan) != self.envelope:
            raise ApprovalError(
                f"plan {plan.name!r} changed after {self.approved_by} approved it: approve it again"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON (ISO times; ``valid_from`` and ``max_runs`` only when set,
        so that an approval signed without them still verifies)."""
        d = asdict(self)
        d["approved_at"] = self.approved_at.isoformat()
        d["expires_at"] = self.expires_at.isoformat()
        d["envelope"] = self.envelope.to_dict()
        if self.valid_from is None:
            del d["valid_from"]
        else:
            d["valid_from"] = self.valid_from.isoformat()
        if self.max_runs is None:
            del d["max_runs"]
        return d

    def save(self, path: Path) -> None:
        """Write it as JSON, atomically."""
        write_atomic(path, json.dumps(self.to_dict(), indent=2).encode())

    @classmethod
    def from_dict(cls, d: Any) -> Approval:
        """Back from :meth:`to_dict`.

        Raises
        ------
        ApprovalError
            When ``d`` is not an approval.
        """
        try:
            return cls(
                str(d["approved_by"]),
                _utc(d["approved_at"]),
                _utc(d["expires_at"]),
                str(d["plan_name"]),
                str(d["plan_sha256"]),
                None if d.get("plan_file_sha256") is None else str(d["plan_file_sha256"]),
                Envelope.from_dict(d["envelope"]),
                str(d["key_id"]),
                str(d["signature"]),
                None if d.get("valid_from") is None else _utc(d["valid_from"]),
                None if d.get("max_runs") is None else _count(d["max_runs"]),
            )
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ApprovalError(f"not an approval ({type(exc).__name__}: {exc})") from None

    @classmethod
    def load(cls, path: Path) -> Approval:
        """Read an approval file.

        Raises
        ------
        ApprovalError
            When it is missing or not an approval.
        """
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ApprovalError(f"{path}: no approval there") from None
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ApprovalError(f"{path}: not an approval ({type(exc).__name__}: {exc})") from None
        try:
            return cls.from_dict(d)
        except ApprovalError as exc:
            raise ApprovalError(f"{path}: {exc}") from None


def _utc(text: Any) -> datetime:
    t = datetime.fromisoformat(str(text))
    if t.tzinfo is None:
        raise ValueError(f"time without a zone: {text!r}")
    return t


def _count(value: Any) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise TypeError(f"not a whole number: {value!r}")
    return value


@dataclass(frozen=True)
class Spend:
    """One run's use of an approval that counts its runs, signed as approvals are.

    Attributes
    ----------
    approval
        :meth:`Approval.digest` of the approval spent.
    run_id
        The run that spent it.
    n
        Which of the approval's runs this is, from 1.
    at
        When it was spent, UTC.
    key_id
        Which key signed it.
    signature
        Ed25519 signature (base64) of every other field.
    """

    approval: str
    run_id: str
    n: int
    at: datetime
    key_id: str
    signature: str

    def _payload(self) -> bytes:
        d = self.to_dict()
        del d["signature"]
        return json.dumps(d, sort_keys=True, separators=(",", ":")).encode()

    def check(self, approval: Approval, keys: ApprovalKeys) -> None:
        """The record is this agent's, unaltered, of ``approval``, within its runs.

        Raises
        ------
        ApprovalError
            When it does not verify, names another approval, or counts past
            ``max_runs``.
        """
        if self.key_id != keys.key_id or not keys.verifies(self._payload(), self.signature):
            raise ApprovalError(
                f"the record of run {self.n} of the approval by {approval.approved_by} does "
                "not verify: altered, or signed by another agent's key"
            )
        if self.approval != approval.digest():
            raise ApprovalError(f"the record of run {self.n} is of another approval")
        if approval.max_runs is None or not 1 <= self.n <= approval.max_runs:
            raise ApprovalError(
                f"run {self.n} of the approval by {approval.approved_by} is past the "
                f"{approval.max_runs} run(s) it covers"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON (ISO time)."""
        d = asdict(self)
        d["at"] = self.at.isoformat()
        return d

    def save(self, path: Path) -> None:
        """Write it as JSON, atomically."""
        write_atomic(path, json.dumps(self.to_dict(), indent=2).encode())

    @classmethod
    def from_dict(cls, d: Any) -> Spend:
        """Back from :meth:`to_dict`.

        Raises
        ------
        ApprovalError
            When ``d`` is not a spend record.
        """
        try:
            return cls(
                str(d["approval"]),
                str(d["run_id"]),
                _count(d["n"]),
                _utc(d["at"]),
                str(d["key_id"]),
                str(d["signature"]),
            )
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ApprovalError(f"not a spend record ({type(exc).__name__}: {exc})") from None

    @classmethod
    def load(cls, path: Path) -> Spend:
        """Read a spend record file.

        Raises
        ------
        ApprovalError
            When it is missing or not a spend record.
        """
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ApprovalError(f"{path}: no record of the run's use of its approval") from None
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ApprovalError(f"{path}: not a spend record ({type(exc).__name__})") from None
        try:
            return cls.from_dict(d)
        except ApprovalError as exc:
            raise ApprovalError(f"{path}: {exc}") from None


def approve(
    plan: Plan,
    by: str,
    keys: ApprovalKeys,
    *,
    now: datetime | None = None,
    valid_for_s: float = 8 * 3600.0,
    plan_file_sha256: str | None = None,
    valid_from: datetime | None = None,
    max_runs: int | None = None,
) -> Approval:
    """A signed approval of ``plan`` by ``by``, signed at ``now``, valid for
    ``valid_for_s`` seconds from ``valid_from`` (default ``now``), for at most
    ``max_runs`` runs each spent with a signed :class:`Spend` (``None``: any number).

    Raises
    ------
    ApprovalError
        When no name is given (an approval must say who), or the validity is not a
        positive, finite number of seconds.
    """
    if not by.strip():
        raise ApprovalError("an approval needs the approver's name")
    if not (math.isfinite(valid_for_s) and valid_for_s > 0):
        raise ApprovalError(f"an approval must last a positive time, not {valid_for_s!r} s")
    if max_runs is not None and max_runs < 1:
        raise ApprovalError(f"an approval must cover at least one run, not {max_runs}")
    t = now or datetime.now(UTC)
    begins = valid_from or t
    unsigned = Approval(
        by.strip(),
        t,
        begins + timedelta(seconds=valid_for_s),
        plan.name,
        plan_hash(plan),
        plan_file_sha256,
        Envelope.of(plan),
        keys.key_id,
        "",
        valid_from,
        max_runs,
    )
    return replace(unsigned, signature=keys.sign(unsigned._payload()))


@dataclass(frozen=True)
class ApprovalStore:
    """Approvals kept in a directory (``DATA_DIR/approvals``), one file per plan file.

    Attributes
    ----------
    root
        The directory.
    """

    root: Path

    def path_for(self, plan_file_sha256: str) -> Path:
        """Where the approval of a plan file with this SHA-256 lives."""
        return self.root / f"{plan_file_sha256[:32]}.json"

    def save(self, approval: Approval) -> Path:
        """Keep ``approval`` (it must name its plan file's SHA-256)."""
        if approval.plan_file_sha256 is None:
            raise ApprovalError("only the approval of a plan file can be stored")
        self.root.mkdir(parents=True, exist_ok=True)
        path = self.path_for(approval.plan_file_sha256)
        approval.save(path)
        return path

    def find(self, plan_file: Path) -> Approval:
        """The stored approval of exactly this plan file.

        Raises
        ------
        ApprovalError
            When there is none (the file was never approved, or changed since).
        """
        sha = file_sha256(plan_file)
        path = self.path_for(sha)
        if not path.is_file():
            raise ApprovalError(
                f"{plan_file} (SHA-256 {sha[:16]}…) has no approval: approve it with "
                f"'stepagent approve {plan_file} --as NAME' (a changed plan needs a new one)"
            )
        approval = Approval.load(path)
        if approval.plan_file_sha256 != sha:
            raise ApprovalError(f"{path}: made for another plan file")
        return approval
