"""Signed approvals: who, until when, exactly which plan and limits — and nothing else."""

from __future__ import annotations

import json
import os
import stat
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from agent.errors import ApprovalError
from agent.plan import load_plan, parse_plan
from agent.run import Approval, ApprovalKeys, ApprovalStore, approve, file_sha256, plan_hash

PLAN = Path(__file__).resolve().parents[3] / "config" / "plans" / "heater_tic101_open_loop.yaml"
T0 = datetime(2026, 12, 14, 8, 0, tzinfo=UTC)


def test_an_approval_covers_its_plan_until_it_expires(tmp_path: Path) -> None:
    """Saved and loaded, it covers the same plan before expiry, and not after."""
    keys = ApprovalKeys.load_or_create(tmp_path / "keys")
    plan = load_plan(PLAN)
    a = approve(plan, "J. Operator", keys, now=T0, valid_for_s=3600.0)
    a.save(tmp_path / "approval.json")
    b = Approval.load(tmp_path / "approval.json")
    assert b == a
    b.check(plan, keys, T0 + timedelta(minutes=59))
    with pytest.raises(ApprovalError, match="expired"):
        b.check(plan, keys, T0 + timedelta(hours=1))


def test_any_change_to_the_plan_voids_it() -> None:
    """Moving one limit by 0.1 changes the hash and the approval no longer holds."""
    keys = ApprovalKeys.ephemeral()
    plan = load_plan(PLAN)
    a = approve(plan, "J. Operator", keys, now=T0)
    data = plan.model_dump(mode="json")
    data["mvs"][0]["high"] = 60.1
    changed = parse_plan(data, "changed")
    assert plan_hash(changed) != plan_hash(plan)
    with pytest.raises(ApprovalError, match="changed after"):
        a.check(changed, keys, T0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("approved_by", "Someone Else"),
        ("expires_at", "2027-12-14T08:00:00+00:00"),
        ("plan_sha256", "0" * 64),
    ],
)
def test_an_edited_approval_does_not_verify(tmp_path: Path, field: str, value: str) -> None:
    """Changing any field of the stored file (the name, the expiry, the hash) breaks the
    signature: the approval is refused."""
    keys = ApprovalKeys.load_or_create(tmp_path / "keys")
    plan = load_plan(PLAN)
    path = tmp_path / "approval.json"
    approve(plan, "J. Operator", keys, now=T0).save(path)
    doc = json.loads(path.read_text())
    doc[field] = value
    path.write_text(json.dumps(doc))
    with pytest.raises(ApprovalError, match="does not verify"):
        Approval.load(path).check(plan, keys, T0)


def test_an_edited_limit_in_the_signed_envelope_does_not_verify(tmp_path: Path) -> None:
    """Widening the approved MV limit inside approval.json is caught by the signature."""
    keys = ApprovalKeys.load_or_create(tmp_path / "keys")
    plan = load_plan(PLAN)
    path = tmp_path / "approval.json"
    approve(plan, "J. Operator", keys, now=T0).save(path)
    doc = json.loads(path.read_text())
    doc["envelope"]["mvs"][0]["high"] = 75.0
    path.write_text(json.dumps(doc))
    with pytest.raises(ApprovalError, match="does not verify"):
        Approval.load(path).check(plan, keys, T0)


def test_another_agents_key_does_not_verify() -> None:
    """An approval signed with another key is refused."""
    plan = load_plan(PLAN)
    a = approve(plan, "J. Operator", ApprovalKeys.ephemeral(), now=T0)
    with pytest.raises(ApprovalError, match="does not verify"):
        a.check(plan, ApprovalKeys.ephemeral(), T0)
    forged = replace(a, signature=a.signature[:-4] + "AAA=")
    with pytest.raises(ApprovalError, match="does not verify"):
        forged.check(plan, ApprovalKeys.ephemeral(), T0)


def test_the_key_is_created_0600_and_refused_when_others_can_read_it(tmp_path: Path) -> None:
    """The signing key is private to the agent's user; a group-readable one is refused."""
    keys = ApprovalKeys.load_or_create(tmp_path / "keys")
    path = tmp_path / "keys" / "approval-ed25519.pem"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "keys").stat().st_mode) == 0o700
    assert ApprovalKeys.load_or_create(tmp_path / "keys").key_id == keys.key_id
    os.chmod(path, 0o640)
    with pytest.raises(ApprovalError, match="readable by others"):
        ApprovalKeys.load_or_create(tmp_path / "keys")


def test_the_store_finds_the_approval_of_exactly_this_plan_file(tmp_path: Path) -> None:
    """Stored by the file's SHA-256: the same file is found; the file with one limit
    edited is not (it needs a new approval)."""
    keys = ApprovalKeys.ephemeral()
    plan_file = tmp_path / "plan.yaml"
    plan_file.write_text(PLAN.read_text())
    store = ApprovalStore(tmp_path / "approvals")
    a = approve(
        load_plan(plan_file), "J. Operator", keys, now=T0, plan_file_sha256=file_sha256(plan_file)
    )
    store.save(a)
    assert store.find(plan_file) == a
    plan_file.write_text(PLAN.read_text().replace("high: 60.0", "high: 61.0"))
    with pytest.raises(ApprovalError, match="has no approval"):
        store.find(plan_file)


@pytest.mark.parametrize("hours", [0.0, -1.0, float("nan"), float("inf")])
def test_an_approval_must_last_a_positive_finite_time(hours: float) -> None:
    """No approval for zero, negative, NaN or infinite lifetimes."""
    with pytest.raises(ApprovalError, match="positive time"):
        approve(load_plan(PLAN), "J. Operator", ApprovalKeys.ephemeral(), valid_for_s=hours)


def test_an_approval_says_who() -> None:
    """An empty name is refused."""
    with pytest.raises(ApprovalError, match="name"):
        approve(load_plan(PLAN), "  ", ApprovalKeys.ephemeral(), now=T0)


def test_a_counting_approval_needs_a_genuine_spend_record_at_recovery(tmp_path: Path) -> None:
    """A run directory under an approval of 2 runs is trusted only with its signed record
    of one of them: none, one past the count, one of another approval or one altered is
    refused, naming why."""
    from agent.run.kernel.approval import Spend
    from agent.run.record.rundir import RunDir
    from agent.run.recovery import _trusted_plan  # the one check recovery makes first

    keys = ApprovalKeys.ephemeral()
    plan = load_plan(PLAN)
    a = approve(plan, "J. Operator", keys, now=T0, max_runs=2)
    other = approve(plan, "J. Operator", keys, now=T0 + timedelta(seconds=1), max_runs=2)
    rd = RunDir.create(tmp_path, plan, T0)
    a.save(rd.path / "approval.json")
    with pytest.raises(ApprovalError, match="no record of the run's use"):
        _trusted_plan(rd, keys)
    a.spend(keys, "run-1", 2, T0).save(rd.path / "spend.json")
    assert _trusted_plan(rd, keys) == plan
    past = Spend(a.digest(), "run-3", 3, T0, keys.key_id, "")
    replace(past, signature=keys.sign(past._payload())).save(rd.path / "spend.json")
    with pytest.raises(ApprovalError, match="past the 2 run"):
        _trusted_plan(rd, keys)
    other.spend(keys, "run-1", 1, T0).save(rd.path / "spend.json")
    with pytest.raises(ApprovalError, match="of another approval"):
        _trusted_plan(rd, keys)
    altered = replace(a.spend(keys, "run-1", 1, T0), n=2)
    altered.save(rd.path / "spend.json")
    with pytest.raises(ApprovalError, match="does not verify"):
        _trusted_plan(rd, keys)
    with pytest.raises(ApprovalError, match="all are spent"):
        a.spend(keys, "run-3", 3, T0)


def test_an_approval_signs_its_start_and_run_count_and_old_ones_still_verify() -> None:
    """``approved_at`` is the signing time, ``valid_from`` and ``max_runs`` are signed
    (changing either voids it), it is refused before it begins, and an approval signed
    without them (every one made before) verifies as it did."""
    keys = ApprovalKeys.ephemeral()
    plan = load_plan(PLAN)
    begins = T0 + timedelta(days=2)
    a = approve(plan, "J. Operator", keys, now=T0, valid_from=begins, valid_for_s=3600.0)
    assert (a.approved_at, a.begins_at, a.expires_at) == (T0, begins, begins + timedelta(hours=1))
    with pytest.raises(ApprovalError, match="begins at"):
        a.check(plan, keys, T0 + timedelta(days=1))
    a.check(plan, keys, begins)
    counted = approve(plan, "J. Operator", keys, now=T0, max_runs=3)
    for forged in (replace(counted, max_runs=30), replace(a, valid_from=T0)):
        with pytest.raises(ApprovalError, match="does not verify"):
            Approval.from_dict(forged.to_dict()).check_genuine(plan, keys)
    old = approve(plan, "J. Operator", keys, now=T0)
    assert "max_runs" not in old.to_dict()
    assert "valid_from" not in old.to_dict()
    Approval.from_dict(old.to_dict()).check(plan, keys, T0)
