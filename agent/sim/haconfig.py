"""The history (HA) side of the served plant: each historised variable's ``HA
Configuration`` object (OPC UA Part 11) and PI-like compression properties
(``Compressing``, ``CompDev``, ``ExcDev``), published as the historian's settings change,
and HistoryRead answered from the plant's historian."""

from __future__ import annotations

from datetime import timedelta
from typing import Any

from asyncua import Server, ua
from asyncua.common.instantiate_util import instantiate
from asyncua.common.node import Node

from agent.sim.history_storage import PlantHistoryStorage
from agent.sim.plant import Plant, TagInfo, TagKind
from agent.sim.served import ServedNodes

__all__ = ["add_history_config", "publish_compression", "serve_history"]


async def add_history_config(
    var: Node, name: str, info: TagInfo, ha_type: Node, ns: int, plant: Plant
) -> dict[str, ua.NodeId]:
    """Give a historised variable its HA Configuration and compression properties.

    Parameters
    ----------
    var
        The tag's variable node.
    name
        The plant tag (``TIC-101.PV``).
    info
        Its tag info.
    ha_type
        The HistoricalDataConfigurationType node.
    ns
        The plant's namespace index.
    plant
        The plant (its scan, s, and its start).

    Returns
    -------
    dict
        Property name -> node, for :func:`publish_compression`.
    """
    ha = (
        await instantiate(
            var,
            ha_type,
            nodeid=ua.NodeId(f"{name}.HAConfiguration", ns),
            bname=ua.QualifiedName("HA Configuration", 0),
            dname=ua.LocalizedText("HA Configuration"),
            instantiate_optional=True,
        )
    )[0]
    # Part 11 links the configuration with HasHistoricalConfiguration (a HasComponent subtype).
    await var.delete_reference(ha, ua.ObjectIds.HasComponent, forward=True, bidirectional=True)
    await var.add_reference(
        ha, ua.ObjectIds.HasHistoricalConfiguration, forward=True, bidirectional=True
    )
    scan_ms = plant.spec.scan_s * 1000.0
    await (await ha.get_child(["0:Stepped"])).write_value(
        info.kind is TagKind.MODE, ua.VariantType.Boolean
    )
    await (await ha.get_child(["0:MinTimeInterval"])).write_value(scan_ms, ua.VariantType.Double)
    await (await ha.get_child(["0:MaxTimeInterval"])).write_value(scan_ms, ua.VariantType.Double)
    await (await ha.get_child(["0:StartOfArchive"])).write_value(
        plant.start, ua.VariantType.DateTime
    )
    await (await ha.get_child(["0:StartOfOnlineArchive"])).write_value(
        plant.start, ua.VariantType.DateTime
    )
    fmt = await ha.get_child(["0:ExceptionDeviationFormat"])
    await fmt.write_value(ua.ExceptionDeviationFormat.AbsoluteValue, ua.VariantType.Int32)
    props = {
        "ExceptionDeviation": (await ha.get_child(["0:ExceptionDeviation"])).nodeid,
    }
    for pname, vtype, value in (
        ("Compressing", ua.VariantType.Boolean, False),
        ("CompDev", ua.VariantType.Double, 0.0),
        ("ExcDev", ua.VariantType.Double, 0.0),
    ):
        prop = await var.add_property(
            ua.NodeId(f"{name}.{pname}", ns),
            ua.QualifiedName(pname, ns),
            value,
            vtype,
        )
        props[pname] = prop.nodeid
    return props


async def publish_compression(server: Server, plant: Plant, nodes: ServedNodes, name: str) -> None:
    """Serve a historised tag's compression settings as its historian has them now."""
    spec = plant.historian.archives[name].spec
    props = nodes.props[name]
    await server.write_attribute_value(
        props["Compressing"], ua.DataValue(ua.Variant(spec.compressing, ua.VariantType.Boolean))
    )
    await server.write_attribute_value(
        props["CompDev"], ua.DataValue(ua.Variant(spec.comp_dev, ua.VariantType.Double))
    )
    await server.write_attribute_value(
        props["ExcDev"], ua.DataValue(ua.Variant(spec.exc_dev, ua.VariantType.Double))
    )
    await server.write_attribute_value(
        props["ExceptionDeviation"],
        ua.DataValue(ua.Variant(spec.exc_dev if spec.compressing else 0.0, ua.VariantType.Double)),
    )


def serve_history(
    iserver: Any,
    plant: Plant,
    nodes: ServedNodes,
    history_page: int,
    clock_offset: timedelta = timedelta(0),
) -> None:
    """Answer HistoryRead of the historised tags' nodes from the plant's historian,
    ``history_page`` values a response before a continuation point, stamped by the DCS's
    clock (``clock_offset`` ahead of the plant's)."""
    iserver.history_manager.set_storage(
        PlantHistoryStorage(
            plant.historian,
            {nodes.nodes[n]: n for n, i in plant.tags.items() if i.historised and n in nodes.nodes},
            plant.start + clock_offset,
            max_values=history_page,
        )
    )
