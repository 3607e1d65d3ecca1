"""The ``Objects/Simulation`` object: ``SimTime`` (DateTime) and ``SimSeconds`` (Double),
the ``Lockstep`` and ``Plant`` properties, and the scenario methods (``Advance``,
``InjectDisturbance``, ``SetStatus``, ...), each callback checking its arguments' types
and answering a refusal of the plant as ``BadInvalidArgument``."""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any

from asyncua import ua
from asyncua.common.node import Node

from agent.errors import SimulationError
from agent.logs import get_logger
from agent.sim.plant import Plant
from agent.sim.served import ServedNodes

__all__ = ["SimMethod", "add_simulation", "bind"]

_log = get_logger(__name__)


@dataclass(frozen=True)
class SimMethod:
    """One method of the Simulation object.

    Attributes
    ----------
    name
        Its browse name (``Advance``).
    body
        What it does, given its arguments' values.
    inputs, outputs
        Its arguments' and results' VariantTypes.
    """

    name: str
    body: Callable[..., Awaitable[Any]]
    inputs: list[ua.VariantType]
    outputs: list[ua.VariantType]


def bind(
    types: list[ua.VariantType], body: Callable[..., Awaitable[Any]]
) -> Callable[..., Awaitable[Any]]:
    """An asyncua method callback: check the argument types, run, map refusals."""

    async def callback(parent: ua.NodeId, *args: ua.Variant) -> Any:
        if len(args) != len(types) or any(
            not isinstance(a, ua.Variant) or a.VariantType != t
            for a, t in zip(args, types, strict=True)
        ):
            return ua.StatusCode(ua.StatusCodes.BadTypeMismatch)
        try:
            return await body(*(a.Value for a in args))
        except SimulationError as exc:
            _log.info("scenario method refused", reason=str(exc))
            return ua.StatusCode(ua.StatusCodes.BadInvalidArgument)

    return callback


async def add_simulation(
    objects: Node,
    ns: int,
    plant: Plant,
    lockstep: bool,
    methods: Sequence[SimMethod],
    nodes: ServedNodes,
) -> None:
    """Add the Simulation object under ``objects`` (its time nodes noted in ``nodes``)."""
    sim = await objects.add_object(ua.NodeId("Simulation", ns), ua.QualifiedName("Simulation", ns))
    simtime = await sim.add_variable(
        ua.NodeId("Simulation.SimTime", ns),
        ua.QualifiedName("SimTime", ns),
        plant.now,
        ua.VariantType.DateTime,
    )
    simsec = await sim.add_variable(
        ua.NodeId("Simulation.SimSeconds", ns),
        ua.QualifiedName("SimSeconds", ns),
        plant.t_s,
        ua.VariantType.Double,
    )
    nodes.simtime, nodes.simseconds = simtime.nodeid, simsec.nodeid
    await sim.add_property(
        ua.NodeId("Simulation.Lockstep", ns),
        ua.QualifiedName("Lockstep", ns),
        lockstep,
        ua.VariantType.Boolean,
    )
    await sim.add_property(
        ua.NodeId("Simulation.Plant", ns),
        ua.QualifiedName("Plant", ns),
        plant.spec.name,
        ua.VariantType.String,
    )
    for method in methods:
        await sim.add_method(
            ua.NodeId(f"Simulation.{method.name}", ns),
            ua.QualifiedName(method.name, ns),
            bind(method.inputs, method.body),
            method.inputs,
            method.outputs,
        )
