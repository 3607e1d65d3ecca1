"""The standard address space each simulated server starts from: the process's copy is
the one asyncua fills, servers made from it do not share a change, and a stopped
server's nodes go without the garbage collector."""

from __future__ import annotations

import asyncio
import gc
from typing import Any

import pytest
from asyncua import Server, ua
from asyncua.server.address_space import NodeData

from agent.sim import Plant, PlantFile, SimServer
from agent.sim.aspace import use_shared_standard_nodes

from ..conftest import free_port

pytestmark = pytest.mark.asyncio


def _snapshot(server: Server) -> dict[Any, Any]:
    return {
        nodeid: (
            {  # what a client reads, not when the server wrote it
                k: (v.value.Value, v.value.StatusCode) if v.value else None
                for k, v in data.attributes.items()
            },
            list(data.references),
        )
        for nodeid, data in server.iserver.aspace._nodes.items()
    }


async def _shared_server() -> Server:
    server = Server()
    use_shared_standard_nodes(server.iserver)
    await server.init()
    return server


async def test_a_copied_address_space_is_the_one_asyncua_fills() -> None:
    """Every node, attribute value and reference of a server made from the copy equals
    a fresh fill's (the second shared server is the first made from the copy)."""
    async with asyncio.timeout(60):
        await _shared_server()  # fills the process's copy, if no test did yet
        copied = await _shared_server()
        fresh = Server()
        await fresh.init()
    a, b = _snapshot(copied), _snapshot(fresh)
    assert a.keys() == b.keys()
    own = {  # each server's own times (start, now, and asyncua's build date: now too)
        ua.NodeId(ua.ObjectIds.Server_ServerStatus),
        ua.NodeId(ua.ObjectIds.Server_ServerStatus_StartTime),
        ua.NodeId(ua.ObjectIds.Server_ServerStatus_CurrentTime),
        ua.NodeId(ua.ObjectIds.Server_ServerStatus_BuildInfo),
        ua.NodeId(ua.ObjectIds.Server_ServerStatus_BuildInfo_BuildDate),
    }
    differ = [n for n in a if n not in own and a[n] != b[n]]
    assert differ == []


async def test_servers_made_from_the_copy_do_not_share_a_change() -> None:
    """A namespace registered (asyncua appends to the array it read) and a value written
    on one server are not seen by the next one."""
    async with asyncio.timeout(60):
        first = await _shared_server()
        idx = await first.register_namespace("urn:stepagent:test:one")
        node = await first.nodes.objects.add_variable(idx, "X", 1.0)
        await node.write_value(2.0)
        second = await _shared_server()
        namespaces = await second.get_namespace_array()
    assert "urn:stepagent:test:one" not in namespaces
    assert node.nodeid not in second.iserver.aspace._nodes
    objects = second.iserver.aspace._nodes[ua.NodeId(ua.ObjectIds.ObjectsFolder)]
    assert all(r.NodeId != node.nodeid for r in objects.references)


def _nodes_alive() -> int:
    return sum(isinstance(o, NodeData) for o in gc.get_objects())


async def test_a_stopped_server_s_nodes_are_freed_without_a_collection(
    heater_spec: PlantFile,
) -> None:
    """With the collector off, a simulated server started, stopped and dropped leaves
    none of its nodes alive: they do not wait for a full collection to free them with
    the server's cycles (one that walks each of them)."""
    gc.collect()
    before = _nodes_alive()
    gc.disable()
    try:
        srv = SimServer(Plant(heater_spec), port=free_port(), lockstep=True, allow_insecure=True)
        async with asyncio.timeout(60):
            await srv.start()
            assert _nodes_alive() > before + 5_000  # the standard nodes and the plant's
            await srv.stop()
        del srv
        assert _nodes_alive() <= before
    finally:
        gc.enable()
