"""The plan book: what an approval of a plan pointed at the embedded simulation binds
(the plan file, its limits, the DCS configured — not the simulation's port), and the
one name a plan goes by (its file stem)."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import pytest

from agent.errors import ApprovalError
from agent.run import ApprovalKeys, approve
from agent.service.plans import PlanBook, embedded_endpoint

ROOT = Path(__file__).resolve().parents[2]
PLANS = ROOT / "config" / "plans"
PLAN = "heater_tic101_open_loop"
T0 = datetime(2026, 12, 14, 8, 0, tzinfo=UTC)
NAME = embedded_endpoint("unit-a")


def test_an_embedded_plan_names_the_simulation_not_its_port() -> None:
    """Pointed at the embedded simulation, a plan names the instance's; its
    approval holds for the plan of a second book (a restart), and is refused for the
    same plan pointed at a configured DCS, or with one limit moved."""
    keys = ApprovalKeys.ephemeral()
    first = PlanBook(PLANS, embedded=NAME, endpoint=None).get(PLAN).plan
    again = PlanBook(PLANS, embedded=NAME, endpoint=None).get(PLAN).plan
    assert first is not None
    assert again is not None
    assert first.server.endpoint == "opc.tcp://embedded-simulation/unit-a/stepagent/sim"
    assert embedded_endpoint("unit-b") != NAME  # each instance simulates a plant of its own
    signed = approve(first, "op", keys, now=T0)
    signed.check(again, keys, T0)

    configured = PlanBook(PLANS, embedded=None, endpoint=None).get(PLAN).plan
    assert configured is not None
    with pytest.raises(ApprovalError, match="changed after op approved it"):
        signed.check(configured, keys, T0)
    mv = again.mvs[0].model_copy(update={"high": again.mvs[0].high - 0.1})
    moved = again.model_copy(update={"mvs": [mv, *again.mvs[1:]]})
    with pytest.raises(ApprovalError, match="changed after op approved it"):
        signed.check(moved, keys, T0)
