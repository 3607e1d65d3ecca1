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

This reaches into asyncua's internals (``AddressSpace._nodes``, ``NodeData``,
``AttributeValue``); ``tests/sim/test_aspace.py`` checks the copy against a fresh fill,
so an asyncua upgrade that changes them fails there, not in a plant test.
"""

from __future__ import annotations

import copy
import datetime
import enum
from typing import Any

from asyncua import ua
from asyncua.server.address_space import AttributeValue, NodeData
from asyncua.server.internal_server import InternalServer

__all__ = ["release_nodes", "use_shared_standard_nodes"]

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


def _copy(nodes: dict[Any, NodeData]) -> dict[Any, NodeData]:
    out: dict[Any, NodeData] = {}
    for nodeid, data in nodes.items():
        node = NodeData(nodeid)
        node.attributes = {k: AttributeValue(_value(v.value)) for k, v in data.attributes.items()}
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
            await fill(shelf_file)
            _filled = _copy(iserver.aspace._nodes)  # before the server changes any
        else:
            iserver.aspace._nodes = _copy(_filled)

    iserver.load_standard_address_space = load  # this server only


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
