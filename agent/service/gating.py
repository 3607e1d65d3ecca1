"""The service's side of the pre-test gate: a start refused on a NO-GO (before a lease or
an approval is touched), the gate a run ran at its start kept as the plan's last check,
and a lease refusal told in the plan's tag names rather than the server's node ids.

A plan naming nodes the DCS does not have (a plan of another plant) is **UNAVAILABLE**:
its check says so in a report of its own (the nodes named, no checks), the page offers
neither approval nor start, and a start is refused as on a NO-GO.

A check's report carries the engineering units of the plan's MVs and CVs (``units``):
static facts of the tags, read by the check's own session, so the plan's envelope is
shown with them without a DCS read on every listing of the plans."""

from __future__ import annotations

import json
from datetime import datetime
from typing import Any

from agent.checks.gate import run_gate
from agent.dcs.client import DcsClient
from agent.errors import GateRefusedError, LeaseError, UnknownNodeError
from agent.plan import Plan
from agent.run.admission import plan_node
from agent.run.record.clock import Clock
from agent.run.record.rundir import RunDir

__all__ = [
    "UNAVAILABLE",
    "check_plan",
    "gate_at_start",
    "plan_units",
    "refuse_no_go",
    "tag_names",
]

UNAVAILABLE = "UNAVAILABLE"
"""The verdict of a plan whose nodes the DCS does not have."""


async def check_plan(plan: Plan, dcs: DcsClient, clock: Clock) -> dict[str, Any]:
    """The pre-test gate of ``plan`` as the API gives it (``stepagent check --json`` with
    the plant time it was read at), or an UNAVAILABLE report naming the nodes the
    server does not have (``missing``, and ``unavailable``: the sentence)."""
    try:
        report = (await run_gate(plan, dcs)).to_dict()
        report["units"] = await plan_units(plan, dcs)
    except UnknownNodeError as exc:
        report = {
            "plan": plan.name,
            "verdict": UNAVAILABLE,
            "window_s": None,
            "results": [],
            "missing": list(exc.nodes),
            "unavailable": str(exc),
        }
    return {**report, "checked_at": clock.now().isoformat()}


async def plan_units(plan: Plan, dcs: DcsClient) -> dict[str, str]:
    """The engineering units each MV node and CV of ``plan`` publishes (its
    ``EngineeringUnits``; ``""`` when it has none), read once per client (the gate has
    read most of them already)."""
    tags = [mv.node for mv in plan.mvs] + [cv.tag for cv in plan.cvs]
    return {t: (await dcs.meta(t)).units for t in dict.fromkeys(tags)}


def refuse_no_go(plan_id: str, last: dict[str, Any] | None) -> None:
    """Refuse a start of ``plan_id`` whose last gate report ``last`` said NO-GO.

    Raises
    ------
    GateRefusedError
        Naming when it was checked and the failing checks (or the nodes the DCS does
        not have), in one sentence.
    """
    if last is not None and last.get("verdict") == UNAVAILABLE:
        raise GateRefusedError(
            f"{plan_id} was not started: {last.get('unavailable')} — a plan of another "
            "plant, or its tag map is wrong; no approval was spent"
        )
    if last is None or last.get("verdict") != "NO-GO":
        return
    failing = [
        f"{r['check']} {r['tag']}" for r in last.get("results", []) if r.get("status") == "FAIL"
    ]
    raise GateRefusedError(
        f"{plan_id} was not started: its last pre-test check ({last.get('checked_at')}, "
        f"plant time) said NO-GO ({', '.join(failing) or 'a check failed'}); check the "
        "plant again once it is fit to test — no approval was spent"
    )


def gate_at_start(rd: RunDir, checked_at: datetime) -> dict[str, Any] | None:
    """The gate report a run wrote at its start (``precheck.json``), with the plant time
    it was read at; ``None`` before it is written or when it cannot be read."""
    try:
        report = json.loads((rd.path / "precheck.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(report, dict):
        return None
    return {**report, "checked_at": checked_at.isoformat(), "at_start": True}


def tag_names(plan: Plan, exc: LeaseError) -> LeaseError:
    """``exc`` with each node id of ``plan`` (an MV's, the watchdog's) replaced by the
    name the plan writes it as (``TIC-101.OP``)."""
    names = [mv.node for mv in plan.mvs]
    if plan.run.heartbeat is not None:
        names.append(plan.run.heartbeat.node)
    message = str(exc)
    for name in names:
        node = plan_node(plan, name)
        if node != name:
            message = message.replace(node, name)
    return LeaseError(message)
