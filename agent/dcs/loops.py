"""The loop map: for each loop, which of PV, SP, OP and mode exist, and how its mode reads.

DCSs disagree on loops. Most OPC UA servers expose ISA tags as ``TAG.PV``, ``TAG.SP``,
``TAG.OP`` and ``TAG.MODE`` with the mode as a number (the plan's ``modes`` table says
which). Foundation Fieldbus and DeltaV blocks have a *target* mode (what the operator
asked) and an *actual* mode (what the block does), each a bitmask (:data:`FF_MODE_BITS`).
A hand controller or a valve positioner may have only an OP, and perhaps a mode.

Logical tags stay ``TAG.PARAM`` (the plan's ``tags`` map turns each into a NodeId, any
namespace, string or numeric); a separate target mode is ``TAG.MODE_TARGET``. The actual
mode is what the agent judges; where a target exists it must show the same mode, or the
loop is on its way somewhere else (a shed loop, an operator's request not yet done).

Nothing else in the agent spells out ``TAG.MODE`` or compares mode numbers: the gate, the
guard and the monitor ask :meth:`LoopMap.judge`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:  # only its shape: the plan imports this module, and must not pull asyncua in
    from agent.dcs.client import Reading

__all__ = [
    "DEFAULT_MODE_NUMBERS",
    "FF_MODE_BITS",
    "LOOP_PARAMS",
    "Loop",
    "LoopMap",
    "ModeCheck",
    "ModeCoding",
]

#: Foundation Fieldbus (and DeltaV) mode bits, highest priority first.
FF_MODE_BITS: Mapping[str, int] = {
    "OOS": 128,
    "IMAN": 64,
    "LO": 32,
    "MAN": 16,
    "AUTO": 8,
    "CAS": 4,
    "RCAS": 2,
    "ROUT": 1,
}
#: The mode numbers of a plan that gives none (and of the bundled simulation).
DEFAULT_MODE_NUMBERS: Mapping[str, int] = {"MAN": 0, "AUTO": 1, "CAS": 2}
#: The parameters a loop may have.
LOOP_PARAMS = ("PV", "SP", "OP", "MODE")


@dataclass(frozen=True)
class ModeCoding:
    """How a mode node's value reads as a mode.

    Attributes
    ----------
    kind
        ``numbers``: the value is one of ``values``. ``bitmask``: the value's bits are
        ``values``' and the mode is the highest-priority bit set (largest first).
    values
        Mode name -> number, or -> bit.
    """

    kind: Literal["numbers", "bitmask"] = "numbers"
    values: Mapping[str, int] = field(default_factory=lambda: dict(DEFAULT_MODE_NUMBERS))

    def name(self, value: float) -> str | None:
        """The mode ``value`` means (``None``: no mode this coding knows)."""
        if not math.isfinite(value) or value != round(value):
            return None
        v = round(value)
        if self.kind == "numbers":
            return next((k for k, n in self.values.items() if n == v), None)
        for mode, bit in sorted(self.values.items(), key=lambda kv: -kv[1]):
            if v > 0 and v & bit:
                return mode
        return None

    def shown(self, value: float) -> str:
        """The mode as people read it: its name, or the raw value when it has none."""
        name = self.name(value)
        return name if name is not None else f"{value:g} (not a mode of this plan)"


@dataclass(frozen=True)
class Loop:
    """One loop's nodes.

    Attributes
    ----------
    tag
        The loop (``TIC-101``).
    params
        Which of PV, SP, OP and MODE it has.
    mode_target
        Its target mode is a node of its own (``TAG.MODE_TARGET``); ``TAG.MODE`` is the
        actual mode.
    """

    tag: str
    params: frozenset[str] = frozenset(LOOP_PARAMS)
    mode_target: bool = False

    def node(self, param: str) -> str | None:
        """``TAG.PARAM``, or ``None`` when the loop has no such node."""
        return f"{self.tag}.{param}" if param in self.params else None

    @property
    def mode_nodes(self) -> list[str]:
        """The nodes its mode is read from: the actual mode, then the target."""
        if "MODE" not in self.params:
            return []
        return [f"{self.tag}.MODE"] + ([f"{self.tag}.MODE_TARGET"] if self.mode_target else [])

    def recorded(self, params: Sequence[str] = LOOP_PARAMS) -> list[str]:
        """Its nodes among ``params`` (the mode nodes for MODE), in that order."""
        out: list[str] = []
        for p in params:
            if p == "MODE":
                out += self.mode_nodes
            elif p in self.params:
                out.append(f"{self.tag}.{p}")
        return out


@dataclass(frozen=True)
class ModeCheck:
    """A loop's mode against the one wanted.

    Attributes
    ----------
    ok
        ``True``: in the mode wanted (or the loop has no mode node); ``False``: in
        another; ``None``: a mode node could not be read good (not a takeover).
    shown
        What the loop is in, for a message (``AUTO``, ``MAN (target AUTO)``).
    node
        The node that decided (empty when the loop has no mode).
    """

    ok: bool | None
    shown: str
    node: str = ""


class LoopMap:
    """Every loop a plan names, with the mode coding of its DCS.

    Parameters
    ----------
    loops
        ``{tag: Loop}`` of the loops that differ from the convention; any other tag is
        a loop with all four nodes and one mode node.
    coding
        How mode values read.
    """

    def __init__(self, loops: Mapping[str, Loop] | None = None, coding: ModeCoding | None = None):
        self._loops = dict(loops or {})
        self.coding = coding or ModeCoding()

    def loop(self, tag: str) -> Loop:
        """The loop ``tag`` (the convention when the map does not name it)."""
        return self._loops.get(tag) or Loop(tag)

    def judge_values(
        self, tag: str, want: str, actual: Reading | None, target: Reading | None = None
    ) -> ModeCheck:
        """Judge a loop's mode from its mode readings (actual, and target where it has one).

        Parameters
        ----------
        tag
            The loop.
        want
            The mode wanted (``MAN``, ``AUTO``, ``CAS``).
        actual, target
            The readings of ``TAG.MODE`` and ``TAG.MODE_TARGET`` (``None``: not read).
        """
        loop = self.loop(tag)
        nodes = loop.mode_nodes
        if not nodes:
            return ModeCheck(True, "no mode node")
        shown_actual = ""
        for node, r in zip(nodes, (actual, target), strict=False):
            if r is None or not r.good or not math.isfinite(r.value):
                status = "not read" if r is None else r.status
                return ModeCheck(None, f"{node} {status}", node)
            name = self.coding.name(r.value)
            if node.endswith(".MODE_TARGET"):
                if name != want:
                    shown = f"{shown_actual} (target {self.coding.shown(r.value)})"
                    return ModeCheck(False, shown, node)
            else:
                shown_actual = self.coding.shown(r.value)
                if name != want:
                    return ModeCheck(False, shown_actual, node)
        return ModeCheck(True, want, nodes[0])

    def judge(self, tag: str, want: str, readings: Mapping[str, Reading]) -> ModeCheck:
        """Judge a loop's mode from a scan's readings (its mode nodes among them)."""
        return self.judge_values(
            tag, want, readings.get(f"{tag}.MODE"), readings.get(f"{tag}.MODE_TARGET")
        )
