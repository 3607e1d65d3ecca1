"""Approval records: who, when, expiry, and a hash that any change to the plan voids."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from agent.errors import GuardRefusedError
from agent.plan import load_plan, parse_plan
from agent.run import Approval, approve, plan_hash

PLAN = Path(__file__).resolve().parents[2] / "config" / "plans" / "heater_tic101_open_loop.yaml"
T0 = datetime(2026, 12, 14, 8, 0, tzinfo=UTC)


def test_an_approval_covers_its_plan_until_it_expires(tmp_path: Path) -> None:
    """Saved and loaded, it covers the same plan before expiry, and not after."""
    plan = load_plan(PLAN)
    a = approve(plan, "J. Operator", T0, valid_for_s=3600.0)
    a.save(tmp_path / "approval.json")
    b = Approval.load(tmp_path / "approval.json")
    assert b == a
    b.check(plan, T0 + timedelta(minutes=59))
    with pytest.raises(GuardRefusedError, match="expired"):
        b.check(plan, T0 + timedelta(hours=1))


def test_any_change_to_the_plan_voids_it() -> None:
    """Moving one limit by 0.1 changes the hash and the approval no longer holds."""
    plan = load_plan(PLAN)
    a = approve(plan, "J. Operator", T0)
    data = plan.model_dump(mode="json")
    data["mvs"][0]["high"] = 60.1
    changed = parse_plan(data, "changed")
    assert plan_hash(changed) != plan_hash(plan)
    with pytest.raises(GuardRefusedError, match="changed after"):
        a.check(changed, T0)


def test_an_approval_says_who() -> None:
    """An empty name is refused."""
    with pytest.raises(GuardRefusedError, match="name"):
        approve(load_plan(PLAN), "  ", T0)
