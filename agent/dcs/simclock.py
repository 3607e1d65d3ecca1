"""The simulated plant's clock seen from the agent: lockstep over OPC UA.

The simulated server (``stepagent sim --lockstep``) moves plant time only when asked
through its ``Simulation.Advance`` method; :func:`simulation_advance` gives the plant's
time now and the ``advance`` a :class:`~agent.run.record.clock.LockstepClock` calls (the run
builds the clock: ``dcs`` does not import ``run``). Only for the simulation: a real DCS
has no such method and the run uses the wall clock.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from datetime import UTC, datetime

from asyncua import ua

from agent.dcs.client import DcsClient
from agent.errors import PlantRejectedError, TransportError
from agent.logs import get_logger

_log = get_logger(__name__)

__all__ = ["SimulationAdvance", "simulation_advance", "simulation_time"]


async def simulation_time(dcs: DcsClient) -> datetime:
    """Plant time of the simulation (``Simulation.SimTime``), UTC.

    Raises
    ------
    PlantRejectedError
        When the server is not the stepagent simulation.
    """
    dv = (await dcs._read_raw([ua.NodeId("Simulation.SimTime", dcs._ns)]))[0]
    if dv.Value is None or not dv.StatusCode.is_good():
        raise PlantRejectedError("Simulation.SimTime", dv.StatusCode.name, "not a simulation")
    t: datetime = dv.Value.Value
    return t if t.tzinfo else t.replace(tzinfo=UTC)


RECONNECT_ATTEMPTS = 6  # reconnects before an advance gives up (1 + 2 + ... + 32 s wall)


async def _advance_once(dcs: DcsClient, seconds: float) -> datetime:
    client = dcs._require()
    with dcs.translated("Simulation.Advance", "Simulation.Advance"):
        async with asyncio.timeout(dcs._timeout):
            await client.get_node(ua.NodeId("Simulation", dcs._ns)).call_method(
                ua.NodeId("Simulation.Advance", dcs._ns),
                ua.Variant(seconds, ua.VariantType.Double),
            )
    return await simulation_time(dcs)


@dataclass(frozen=True)
class SimulationAdvance:
    """What a lockstep clock needs of the served simulation.

    Attributes
    ----------
    start
        Plant time now, UTC.
    advance
        Advances the plant by a number of seconds and returns the new plant time.
    """

    start: datetime
    advance: Callable[[float], Awaitable[datetime]]


async def simulation_advance(
    dcs: DcsClient, *, reconnect_attempts: int = RECONNECT_ATTEMPTS
) -> SimulationAdvance:
    """Plant time and an ``advance`` through ``Simulation.Advance``.

    Plant time stands still while the server is away, so an advance that finds the
    connection lost reconnects (backoff in wall time: nothing else can pass) and tries
    again; only when every reconnect fails does it raise :class:`TransportError`. A
    restarted server is found by the client (its start time changed) and judged by the
    run, not here.
    """

    async def advance(seconds: float) -> datetime:
        try:
            return await _advance_once(dcs, seconds)
        except TransportError as exc:
            _log.warning("simulation advance failed; reconnecting", reason=str(exc))
        await dcs.reconnect(attempts=reconnect_attempts, first_delay_s=1.0)
        return await _advance_once(dcs, seconds)

    return SimulationAdvance(await simulation_time(dcs), advance)
