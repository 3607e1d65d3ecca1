"""The address space built from the plant's tags: an object per loop or indicator
(``Objects/<TAG>``) with a variable per tag, its NodeId the layout's name (``TAG.PARAM``,
or ``TAG/PV.CV`` ...): analog values AnalogItemType with EURange and EngineeringUnits,
modes Int32 (with EnumStrings ``MAN``, ``AUTO``, ``CAS`` in the ISA layout, a target and
an actual node of Fieldbus bits in the Fieldbus one), each with its description, its
access levels and, historised, its HA Configuration (:mod:`agent.sim.haconfig`)."""

from __future__ import annotations

from dataclasses import dataclass, replace

from asyncua import Server, ua
from asyncua.common.instantiate_util import instantiate
from asyncua.common.node import Node

from agent.sim.haconfig import add_history_config, publish_compression
from agent.sim.pid import Mode
from agent.sim.plant import Plant, TagInfo, TagKind
from agent.sim.served import ServedLayout, ServedNodes
from agent.sim.units import eu_information

__all__ = ["TagNodes"]

_ACCESS_RO = ua.AccessLevel.CurrentRead.mask
_ACCESS_HIST = ua.AccessLevel.HistoryRead.mask
_ACCESS_RW = ua.AccessLevel.CurrentRead.mask | ua.AccessLevel.CurrentWrite.mask


@dataclass(frozen=True)
class TagNodes:
    """Builds the plant's tags into a server's address space, once.

    Attributes
    ----------
    server
        The asyncua server (initialised, its namespace registered).
    ns
        The plant's namespace index.
    plant
        The plant whose tags are served.
    layout
        The names and node types served.
    omit
        Plant tags not served at all.
    nodes
        Where the nodes built are noted.
    """

    server: Server
    ns: int
    plant: Plant
    layout: ServedLayout
    omit: frozenset[str]
    nodes: ServedNodes

    async def build(self) -> None:
        """Add every tag not omitted, under its loop's or indicator's object."""
        srv = self.server
        objects = srv.nodes.objects
        analog_type = srv.get_node(ua.NodeId(ua.ObjectIds.AnalogItemType))
        ha_type = srv.get_node(ua.NodeId(ua.ObjectIds.HistoricalDataConfigurationType))
        tag_objects: dict[str, Node] = {}
        for name, info in self.plant.tags.items():
            if name in self.omit:
                continue
            tag, param = name.rsplit(".", 1)
            if tag not in tag_objects:
                tag_objects[tag] = await objects.add_object(
                    ua.NodeId(tag, self.ns), ua.QualifiedName(tag, self.ns)
                )
            parent = tag_objects[tag]
            served = self.layout.served_name(name)
            nodeid = ua.NodeId(served, self.ns)
            param = served.rsplit("/", 1)[-1] if "/" in served else param
            if info.kind is TagKind.MODE and self.layout.layout == "fieldbus":
                info = await self._add_target_mode(parent, tag, name, info)
            var = await self._add_variable(parent, name, info, nodeid, param, analog_type)
            await self._describe(var, name, info, ha_type)
            self.nodes.nodes[name] = nodeid
            self.nodes.by_node[nodeid] = info

    async def _add_target_mode(self, parent: Node, tag: str, name: str, info: TagInfo) -> TagInfo:
        """Fieldbus: the target mode node (what the operator asks, writable); the actual
        mode's node (what the block does) is then read only, its info returned."""
        # Target (what the operator asks, writable) and actual (what the block
        # does, read only), each a Fieldbus bit; this plant's blocks never shed.
        target = await parent.add_variable(
            ua.NodeId(f"{tag}/MODE.TARGET", self.ns),
            ua.QualifiedName("MODE.TARGET", self.ns),
            0,
            ua.VariantType.Int32,
        )
        await target.set_writable(info.writable)
        self.nodes.targets[target.nodeid] = name
        self.nodes.by_node[target.nodeid] = info
        return replace(info, writable=False)

    async def _add_variable(
        self,
        parent: Node,
        name: str,
        info: TagInfo,
        nodeid: ua.NodeId,
        param: str,
        analog_type: Node,
    ) -> Node:
        """The tag's variable, of its kind's type."""
        ns = self.ns
        if info.kind is TagKind.ANALOG:
            var = (
                await instantiate(
                    parent,
                    analog_type,
                    nodeid=nodeid,
                    bname=ua.QualifiedName(param, ns),
                    dname=ua.LocalizedText(param),
                    instantiate_optional=False,
                )
            )[0]
            await self._type_analog(var, name, info)
            return var
        if info.kind is TagKind.MODE:
            var = await parent.add_variable(
                nodeid, ua.QualifiedName(param, ns), 0, ua.VariantType.Int32
            )
            if self.layout.layout == "isa":  # a Fieldbus mode is a bitmask, not an enumeration
                await var.add_property(
                    ua.NodeId(f"{name}.EnumStrings", ns),
                    ua.QualifiedName("EnumStrings", 0),
                    [ua.LocalizedText(m.name) for m in Mode],
                    ua.VariantType.LocalizedText,
                )
            return var
        if info.kind is TagKind.COUNTER:
            return await parent.add_variable(
                nodeid, ua.QualifiedName(param, ns), 0, ua.VariantType.Int32
            )
        var = await parent.add_variable(
            nodeid, ua.QualifiedName(param, ns), 0.0, ua.VariantType.Double
        )
        if info.units:
            await self._add_units(var, name, info.units)
        return var

    async def _type_analog(self, var: Node, name: str, info: TagInfo) -> None:
        """An AnalogItemType variable's data type (the tag's), EURange and units."""
        assert info.eu_range is not None  # analog tags always have a range
        dtype = (
            ua.ObjectIds.Float
            if name in self.layout.float32
            else ua.ObjectIds.Int32
            if name in self.layout.int32
            else ua.ObjectIds.Double
        )
        await var.write_attribute(
            ua.AttributeIds.DataType,
            ua.DataValue(ua.Variant(ua.NodeId(dtype), ua.VariantType.NodeId)),
        )
        eurange = await var.get_child(["0:EURange"])
        await eurange.write_value(
            ua.Range(Low=info.eu_range[0], High=info.eu_range[1]),
            ua.VariantType.ExtensionObject,
        )
        await self._add_units(var, name, info.units)

    async def _add_units(self, var: Node, name: str, units: str) -> None:
        await var.add_property(
            ua.NodeId(f"{name}.EngineeringUnits", self.ns),
            ua.QualifiedName("EngineeringUnits", 0),
            eu_information(units),
            ua.VariantType.ExtensionObject,
            ua.NodeId(ua.ObjectIds.EUInformation),
        )

    async def _describe(self, var: Node, name: str, info: TagInfo, ha_type: Node) -> None:
        """The variable's description and access levels, and, historised, its HA side."""
        await var.write_attribute(
            ua.AttributeIds.Description,
            ua.DataValue(
                ua.Variant(ua.LocalizedText(info.description), ua.VariantType.LocalizedText)
            ),
        )
        access = (_ACCESS_RW if info.writable else _ACCESS_RO) | (
            _ACCESS_HIST if info.historised else 0
        )
        for attr in (ua.AttributeIds.AccessLevel, ua.AttributeIds.UserAccessLevel):
            await var.write_attribute(attr, ua.DataValue(ua.Variant(access, ua.VariantType.Byte)))
        if info.historised:
            await var.write_attribute(
                ua.AttributeIds.Historizing,
                ua.DataValue(ua.Variant(True, ua.VariantType.Boolean)),
            )
            self.nodes.props[name] = await add_history_config(
                var, name, info, ha_type, self.ns, self.plant
            )
            await publish_compression(self.server, self.plant, self.nodes, name)
