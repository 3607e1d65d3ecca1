"""How the plant's tags are served, and the record of what is: the layout (ISA names, or
Fieldbus names and mode bits) and the node types (:class:`ServedLayout`), and the nodes
the address space holds for the tags and the simulation (:class:`ServedNodes`), which
the address space's builder fills and the publishing and writes read."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from asyncua import ua

from agent.sim.pid import Mode
from agent.sim.plant import TagInfo, TagKind

__all__ = ["FIELDBUS_BITS", "ServedLayout", "ServedNodes"]

#: The Fieldbus mode bits of the modes the plant's controllers have (the fieldbus layout).
FIELDBUS_BITS: dict[Mode, int] = {Mode.MAN: 16, Mode.AUTO: 8, Mode.CAS: 4}


@dataclass(frozen=True)
class ServedLayout:
    """Names and types the plant's tags are served with.

    Attributes
    ----------
    layout
        ``isa`` (``TAG.PV``, a mode a number) or ``fieldbus`` (``TAG/PV.CV``, a mode a bit).
    float32, int32
        Analog tags served as Float, or as Int32, instead of Double.
    """

    layout: Literal["isa", "fieldbus"] = "isa"
    float32: frozenset[str] = frozenset()
    int32: frozenset[str] = frozenset()

    def variant_type(self, info: TagInfo) -> ua.VariantType:
        """The VariantType a tag's node holds (and a client must write)."""
        if info.kind in (TagKind.MODE, TagKind.COUNTER) or info.name in self.int32:
            return ua.VariantType.Int32
        return ua.VariantType.Float if info.name in self.float32 else ua.VariantType.Double

    def served_name(self, name: str) -> str:
        """The NodeId string a plant tag is served under: ``TAG.PARAM`` (ISA), or in the
        Fieldbus layout ``TAG/PV.CV``, ``TAG/SP.CV``, ``TAG/OUT.CV``, ``TAG/MODE.ACTUAL``
        (and ``TAG/MODE.TARGET``), ``TAG/KC.CV`` ... (the watchdog stays as it is)."""
        tag, param = name.rsplit(".", 1)
        if self.layout == "isa" or tag == "WATCHDOG":
            return name
        fieldbus = {"OP": "OUT.CV", "MODE": "MODE.ACTUAL"}
        return f"{tag}/{fieldbus.get(param, f'{param}.CV')}"


@dataclass
class ServedNodes:
    """The nodes served, filled once as the address space is built.

    Attributes
    ----------
    nodes
        Plant tag -> its node (a Fieldbus mode: the actual mode's).
    by_node
        Node -> the plant tag it serves (a Fieldbus target mode node too).
    targets
        Fieldbus: target mode node -> its loop's ``TAG.MODE``.
    props
        Historised tag -> its compression properties' nodes (``Compressing``, ``CompDev``,
        ``ExcDev``, the HA Configuration's ``ExceptionDeviation``).
    simtime, simseconds
        ``Simulation.SimTime`` and ``Simulation.SimSeconds``, once built.
    """

    nodes: dict[str, ua.NodeId] = field(default_factory=dict)
    by_node: dict[ua.NodeId, TagInfo] = field(default_factory=dict)
    targets: dict[ua.NodeId, str] = field(default_factory=dict)
    props: dict[str, dict[str, ua.NodeId]] = field(default_factory=dict)
    simtime: ua.NodeId | None = None
    simseconds: ua.NodeId | None = None
