"""Admission: what a run must hold and must not meet before anything is read from the
plant — its leases' keys (each MV's node, the watchdog's), no MV an unfinished run has
not returned, no tag the server lacks, and no DCS watchdog armed by someone else."""

from __future__ import annotations

import math
from pathlib import Path

from agent.dcs.client import DcsClient, node_identity
from agent.errors import LeaseError, PlanError, StepAgentError
from agent.plan import Plan
from agent.run.kernel.facts import journal_facts
from agent.run.kernel.lease import lease_key
from agent.run.record.journal import Journal
from agent.run.record.rundir import RunDir

__all__ = ["admit", "lease_keys", "plan_node"]


async def admit(plan: Plan, dcs: DcsClient, runs: Path) -> None:
    """Refuse a run of ``plan`` that an unfinished run under ``runs`` stands in the way
    of, that names a tag the server does not have, or whose DCS watchdog is armed.

    Raises
    ------
    LeaseError
        An MV or the watchdog not returned by another run, or the watchdog armed.
    PlanError
        The server has no node the plan names.
    """
    _unreturned(plan, runs)
    await _check_nodes(plan, dcs)
    await _watchdog_idle(plan, dcs)


def plan_node(plan: Plan, tag: str) -> str:
    """The node a logical tag of ``plan`` names on its server, through its tag map (see
    :func:`~agent.dcs.client.node_identity`): what leases and pending returns compare,
    so that two plans calling one node by different names are held apart."""
    return node_identity(tag, plan.tags, plan.server.namespace_uri)


def lease_keys(plan: Plan) -> list[str]:
    """What a run or recovery of ``plan`` must hold: each MV's node, and the DCS
    watchdog's (by the node, not the plan's logical name)."""
    nodes = [mv.node for mv in plan.mvs]
    if plan.run.heartbeat is not None:
        nodes.append(plan.run.heartbeat.node)
    return [lease_key(plan.server.endpoint, plan_node(plan, n)) for n in nodes]


def _unreturned(plan: Plan, runs: Path) -> None:
    """Refuse an MV that an unfinished run (its agent gone) has not returned, and a DCS
    watchdog it left armed (recovering it may disarm that watchdog).

    Raises
    ------
    LeaseError
        Naming the run and the MV or watchdog: recover it first.
    """
    # By node, not by logical name: another plan may call the same node otherwise.
    mine = {plan_node(plan, mv.node): mv.node for mv in plan.mvs}
    hb = plan.run.heartbeat
    for rd in RunDir.scan(runs).unfinished:
        try:
            other = rd.plan()
        except StepAgentError:
            continue  # unreadable: recovery sets it aside; it never moved this plan's MVs
        if other.server.endpoint != plan.server.endpoint:
            continue
        shared = {mine[n] for n in mine.keys() & {plan_node(other, mv.node) for mv in other.mvs}}
        other_hb = other.run.heartbeat
        same_watchdog = (
            hb is not None
            and other_hb is not None
            and plan_node(other, other_hb.node) == plan_node(plan, hb.node)
        )
        if same_watchdog and journal_facts(Journal.read(rd.journal)).armed:
            shared.add(hb.node if hb else "")
        if shared:
            raise LeaseError(
                f"{', '.join(sorted(shared))}: run {rd.path} did not finish its return "
                f"({rd.state()}); recover it first (stepagent recover)"
            )


async def _check_nodes(plan: Plan, dcs: DcsClient) -> None:
    """Refuse a plan naming a tag the server does not have, before anything is written.

    Raises
    ------
    PlanError
        Naming the first unknown tag.
    """
    hb = plan.run.heartbeat
    tags = plan.recorded_tags()
    if hb is not None:
        tags += [hb.node] + ([hb.state_node] if hb.state_node else [])
    readings = await dcs.read(tags)
    for tag, r in readings.items():
        if r.status in ("BadNodeIdUnknown", "BadNodeIdInvalid"):
            raise PlanError(
                plan.name,
                "tags",
                tag,
                f"the server at {dcs.endpoint} has no such node ({r.status})",
            )


async def _watchdog_idle(plan: Plan, dcs: DcsClient) -> None:
    """Refuse to arm a DCS watchdog somebody else has armed.

    Raises
    ------
    LeaseError
        When the watchdog's state (or, without a state node, its counter) says armed.
    """
    hb = plan.run.heartbeat
    if hb is None:
        return
    node = hb.state_node or hb.node
    r = (await dcs.read([node]))[node]
    if not r.good or not math.isfinite(r.value):
        raise LeaseError(f"{node} cannot be read ({r.status}): the watchdog's state is unknown")
    armed = round(r.value) in hb.armed_states if hb.state_node else round(r.value) != 0
    if armed:
        raise LeaseError(
            f"{node} is {r.value:g}: the DCS watchdog is armed by another agent (or was left "
            "armed); the test cannot start — see that the other agent has finished"
        )
