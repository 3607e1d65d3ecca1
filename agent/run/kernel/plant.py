"""The guard on a live DCS: the one place the write gateway is built.

:func:`plant_guard` hands the runner and recovery a :class:`~agent.run.kernel.guard.Guard`
that writes through :class:`~agent.dcs.gateway.WriteGateway`; nothing outside the safety
kernel holds a gateway, and only the guard calls its ``write``.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import datetime

from agent.dcs.client import DcsClient
from agent.dcs.gateway import WriteGateway
from agent.plan import Plan
from agent.run.kernel.guard import Guard
from agent.run.record.journal import Journal

__all__ = ["plant_guard"]


def plant_guard(
    plan: Plan,
    dcs: DcsClient,
    journal: Journal,
    now: Callable[[], datetime],
    *,
    restarted: Callable[[], bool] = lambda: False,
    approved_until: datetime | None = None,
) -> Guard:
    """The guard of a plan on a live DCS, writing through the one write gateway.

    The gateway is built here, so that nothing outside the safety kernel holds one.

    Parameters
    ----------
    plan
        The approved plan: the guard's envelope.
    dcs
        The connected client the gateway writes through.
    journal
        The run's journal: every write is recorded there before it is sent.
    now
        Plant time (the run's clock).
    restarted
        True once the server's start time differs from the test's (a DCS restart).
    approved_until
        The approval's expiry; no write is sent after it (``None``: no expiry checked,
        as on the way back of a recovery).
    """
    gateway = WriteGateway(dcs, plan.loop_map())
    return Guard(
        plan, gateway, journal, now=now, restarted=restarted, approved_until=approved_until
    )
