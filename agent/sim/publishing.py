"""The plant's values served: every node written at the plant's instant, measurements
stamped every plant step as a DCS scans them, held values (set points, outputs, modes,
tuning) only when they change, so a source timestamp is its last change's (OPC UA
Part 4, 7.7.3); the DCS's clock may be stepped apart from the plant's."""

from __future__ import annotations

from datetime import datetime, timedelta

from asyncua import Server, ua

from agent.sim.pid import Mode
from agent.sim.plant import Plant, TagInfo, TagKind
from agent.sim.served import FIELDBUS_BITS, ServedLayout, ServedNodes

__all__ = ["Publisher"]


class Publisher:
    """Writes the plant's values to the served nodes (the caller holds the plant's lock).

    Parameters
    ----------
    server
        The asyncua server whose nodes are written.
    plant
        The plant served.
    layout
        The names and node types served.
    nodes
        The nodes served (filled by the address space's builder).
    restamp_held
        Every node restamped every step, held values too (some servers do).
    """

    def __init__(
        self,
        server: Server,
        plant: Plant,
        layout: ServedLayout,
        nodes: ServedNodes,
        restamp_held: bool,
    ) -> None:
        self._server = server
        self._plant = plant
        self._layout = layout
        self._nodes = nodes
        self._restamp_held = restamp_held
        self._held: dict[ua.NodeId, tuple[object, int]] = {}  # node -> (value, status) served
        #: How far the DCS's clock is from the plant's (a clock step), added to stamps.
        self.clock_offset = timedelta(0)

    def _datavalue(self, name: str, when: datetime) -> ua.DataValue:
        plant = self._plant
        info = plant.tags[name]
        if not plant.is_good(name):
            return ua.DataValue(
                StatusCode=ua.StatusCode(ua.StatusCodes.BadSensorFailure),
                SourceTimestamp=when,
                ServerTimestamp=when,
            )
        value = plant.value(name)
        if info.kind is TagKind.MODE and self._layout.layout == "fieldbus":
            value = float(FIELDBUS_BITS[Mode(round(value))])
        vtype = self._layout.variant_type(info)
        # An Int32 node holds whole numbers: an analog value is served rounded.
        variant = ua.Variant(round(value) if vtype is ua.VariantType.Int32 else value, vtype)
        return ua.DataValue(
            variant, ua.StatusCode(ua.StatusCodes.Good), SourceTimestamp=when, ServerTimestamp=when
        )

    def _is_held(self, info: TagInfo) -> bool:
        """A value someone sets (stamped when it changes), not a measurement."""
        return not self._restamp_held and (info.writable or info.kind is not TagKind.ANALOG)

    async def publish(self, restamp: bool = False) -> None:
        """Serve the plant's values now: measurements stamped now, held values only
        where they changed (``restamp``: every node stamped now, a clock step)."""
        plant = self._plant
        when = plant.now + self.clock_offset
        srv = self._server
        served = self._nodes
        nodes = [*served.nodes.items(), *((name, node) for node, name in served.targets.items())]
        for name, nodeid in nodes:
            dv = self._datavalue(name, when)
            if self._is_held(plant.tags[name]) and not restamp:
                value = (dv.Value.Value if dv.Value is not None else None, dv.StatusCode.value)
                if self._held.get(nodeid) == value:
                    continue  # its value stands: its source timestamp is its last change's
                self._held[nodeid] = value
            await srv.write_attribute_value(nodeid, dv)
        if served.simtime is not None and served.simseconds is not None:
            await srv.write_attribute_value(
                served.simtime, ua.DataValue(ua.Variant(plant.now, ua.VariantType.DateTime))
            )
            await srv.write_attribute_value(
                served.simseconds, ua.DataValue(ua.Variant(plant.t_s, ua.VariantType.Double))
            )
