"""The simulated plant's clock seen from the agent: lockstep over OPC UA.

The simulated server (``stepagent sim --lockstep``) moves plant time only when asked
through its ``Simulation.Advance`` method; :func:`lockstep_clock` gives the run a
:class:`~agent.run.clock.LockstepClock` that does so. Only for the simulation: a real
DCS has no such method and the run uses the wall clock.
"""

from __future__ import annotations

import asyncio
from datetime import UTC, datetime

from asyncua import ua
from asyncua.ua import uaerrors

from agent.dcs.client import DcsClient
from agent.errors import PlantRejectedError, TransportError
from agent.run.clock import LockstepClock

__all__ = ["lockstep_clock", "simulation_time"]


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


async def lockstep_clock(dcs: DcsClient) -> LockstepClock:
    """A lockstep clock that advances the served simulation through ``Simulation.Advance``."""

    async def advance(seconds: float) -> datetime:
        client = dcs._require()
        try:
            async with asyncio.timeout(dcs._timeout):
                await client.get_node(ua.NodeId("Simulation", dcs._ns)).call_method(
                    ua.NodeId("Simulation.Advance", dcs._ns),
                    ua.Variant(seconds, ua.VariantType.Double),
                )
        except uaerrors.UaStatusCodeError as exc:
            raise PlantRejectedError("Simulation.Advance", type(exc).__name__, "advance") from None
        except (OSError, TimeoutError, ConnectionError) as exc:
            dcs.lost.set()
            raise TransportError(f"Simulation.Advance failed ({exc or 'timed out'})") from None
        return await simulation_time(dcs)

    return LockstepClock(await simulation_time(dcs), advance)
