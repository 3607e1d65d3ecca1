"""The OPC UA standard address space for the simulated plant's servers, filled once per
process and copied for each new server.

asyncua fills its ~6,000 standard nodes from generated code on every ``Server.init()``:
1.5 s of CPU per server on the 2-core CI machine, the largest cost of most integration
tests (each starts a server) and of every restart a test or the service makes. The nodes
as filled hold no callbacks and nothing tied to a server or an event loop, so a copy of
their mutable parts is a fresh address space in 0.15 s: each attribute's holder, each
reference list, and each value that is a list or a structure (asyncua changes some in
place: ``register_namespace`` appends to the NamespaceArray it read). Scalars, NodeIds,
names and texts are shared: asyncua replaces those, never changes them. asyncua's own
cache for this (a ``shelve`` file) is not used: with the dbm module Python has here
(``dbm.dumb``) it rebuilds on every start.

Each browse asks for a reference type's subtypes, which asyncua finds by walking the
type tree again every time (half of building the plant's nodes, which browse the
AnalogItemType and HistoricalDataConfigurationType they instantiate):
:func:`remember_subtypes` keeps each answer for the server's life, as no server here
adds a reference type after ``init()``.

This reaches into asyncua's internals (``AddressSpace._nodes``, ``NodeData``,
``AttributeValue``, ``ViewService._get_sub_ref``); ``tests/sim/test_aspace.py`` checks
the copy against a fresh fill, so an asyncua upgrade that changes them fails there, not
in a plant test.
"""

from __future__ import annotations

import copy
import datetime
import enum
import gc
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from asyncua import ua
from asyncua.server.address_space import AttributeValue, NodeData
from asyncua.server.internal_server import InternalServer

__all__ = [
    "paused_collection",
    "release_nodes",
    "remember_subtypes",
    "use_shared_standard_nodes",
]

_filled: dict[Any, NodeData] | None = None  # NodeId -> NodeData, as filled, never served
_SHARED = (
    int,
    float,
    str,
    bytes,
    type(None),
    datetime.datetime,
    enum.Enum,
    ua.NodeId,
    ua.QualifiedName,
    ua.LocalizedText,
)


def _value(dv: ua.DataValue | None) -> ua.DataValue | None:
    inner = dv.Value.Value if dv is not None and dv.Value is not None else None
    return dv if isinstance(inner, _SHARED) else copy.deepcopy(dv)


@contextmanager
def paused_collection() -> Iterator[None]:
    """The garbage collector paused (and resumed after, if it ran before): for building
    an address space, ~100,000 new objects with no cycles that would otherwise set off
    collections walking the whole heap of a test process (a copy of the standard nodes
    0.2-0.65 s with it running, 0.17 s without)."""
    collecting = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if collecting:
            gc.enable()


def _copy(nodes: dict[Any, NodeData]) -> dict[Any, NodeData]:
    out: dict[Any, NodeData] = {}
    with paused_collection():
        for nodeid, data in nodes.items():
            node = NodeData(nodeid)
            node.attributes = {
                k: AttributeValue(_value(v.value)) for k, v in data.attributes.items()
            }
            node.references = list(data.references)
            node.call = data.call
            out[nodeid] = node
    return out


def use_shared_standard_nodes(iserver: InternalServer) -> None:
    """Make ``iserver``'s ``init()`` take the standard nodes from this process's copy
    (filling it, the first time, the way asyncua does).

    Parameters
    ----------
    iserver
        A server's internal server, before ``Server.init()``.
    """
    fill = iserver.load_standard_address_space

    async def load(shelf_file: Any = None) -> None:
        global _filled
        if _filled is None:
            with paused_collection():  # asyncua adds ~100,000 objects, no cycles
                await fill(shelf_file)
            _filled = _copy(iserver.aspace._nodes)  # before the server changes any
        else:
            iserver.aspace._nodes = _copy(_filled)

    iserver.load_standard_address_space = load  # this server only


def remember_subtypes(iserver: InternalServer) -> None:
    """Make ``iserver``'s browses find each reference type's subtypes once, not by a walk
    of the type tree per reference compared (asyncua's ``ViewService._get_sub_ref``).

    Parameters
    ----------
    iserver
        A server's internal server, after ``Server.init()``; no reference type may be
        added to it later (a subtype added then would not be found).
    """
    view = iserver.view_service
    walk = view._get_sub_ref  # asyncua's generator, recursing through this attribute
    found: dict[ua.NodeId, tuple[ua.NodeId, ...]] = {}

    def subtypes(ref: ua.NodeId) -> Iterator[ua.NodeId]:
        known = found.get(ref)
        if known is None:
            known = found[ref] = tuple(walk(ref))
        return iter(known)

    view._get_sub_ref = subtypes  # this server only


def release_nodes(iserver: InternalServer) -> None:
    """Let a stopped server's nodes go now: its ~130,000 objects (nodes, attributes,
    references) hold no references to each other, so emptied out of the address space
    they are freed at once, instead of with the server's cycles by a full collection of
    the garbage collector (which walks each of them: a fifth of a second a server, in
    every test process and in each restart of the embedded simulation).

    Parameters
    ----------
    iserver
        A stopped server's internal server; it is never started again (a restart builds
        a new server).
    """
    iserver.aspace._nodes = {}
