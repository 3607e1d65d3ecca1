"""A write whose bytes the network holds and delivers after the client gave up on its
session: what the server does with it, seen through the fault proxy; and a slow link."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Unpack

import pytest

from agent.dcs.client import DcsClient
from agent.dcs.connect import ConnectionTiming
from agent.dcs.gateway import WriteGateway
from agent.errors import WriteUnconfirmedError
from agent.sim import Mode, Plant, SimServer

from ..conftest import SERVER_TIMEOUT, free_port
from ..faultproxy import WRITE_REQUEST, FaultProxy, is_request
from ..run.harness import open_loop_plant

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]


@dataclass
class Link:
    """A served heater, the proxy in front of it and a client connected through it."""

    plant: Plant
    server: SimServer
    proxy: FaultProxy
    dcs: DcsClient


@asynccontextmanager
async def _through_proxy(**client: Unpack[ConnectionTiming]) -> AsyncIterator[Link]:
    """The heater served in lockstep, a client connected through the proxy (``client``
    to :class:`DcsClient`: its timing); all under the server timeout."""
    plant = open_loop_plant(600.0)
    server = SimServer(plant, port=free_port(), lockstep=True, allow_insecure=True)
    async with asyncio.timeout(SERVER_TIMEOUT):
        await server.start()
        try:
            async with FaultProxy("127.0.0.1", server.port) as proxy:
                dcs = DcsClient(
                    proxy.endpoint, "urn:stepagent:sim", policy="None", mode="None", **client
                )
                await dcs.connect()
                try:
                    yield Link(plant, server, proxy, dcs)
                finally:
                    proxy.set_latency(0.0)
                    await dcs.close()
        finally:
            await server.stop()


async def _held_write(link: Link) -> float:
    """The OP's next write (value + 4) held in the network, given up, and the client
    reconnected on a new session; returns the OP's value before."""
    gw = WriteGateway(link.dcs)
    before = await gw.current("TIC-101.OP")
    await gw.precision("TIC-101.OP", before)  # the node's type, read beforehand
    link.proxy.hold_from(lambda m: is_request(m, WRITE_REQUEST))
    with pytest.raises(WriteUnconfirmedError):
        await gw.write("TIC-101.OP", before + 4.0)
    await link.dcs.reconnect(attempts=1, first_delay_s=0.0)
    assert link.dcs.session().epoch == 2
    assert await gw.current("TIC-101.OP") == pytest.approx(before)
    return before


async def test_a_held_write_lands_after_the_client_reconnected() -> None:
    """The proxy holds a write and everything after it; the client times out, reconnects
    on a new session and reads the old value; the held bytes then land the write: a read
    cannot prove that a write still in the network will never land."""
    async with _through_proxy(timeout_s=1.0) as link:
        before = await _held_write(link)
        await link.proxy.links[0].release()
        for _ in range(100):
            if link.plant.value("TIC-101.OP") != pytest.approx(before):
                break
            await asyncio.sleep(0.01)
        assert link.plant.value("TIC-101.OP") == pytest.approx(before + 4.0)
        assert link.plant.value("TIC-101.MODE") == float(Mode.MAN)


async def test_a_held_write_is_refused_once_its_session_timed_out() -> None:
    """The same held write, delivered after the server closed its idle session (the
    client asked for 1 s): refused BadSessionClosed, the MV never moves — the old session
    provably gone is what ends a late write's chance to land."""
    async with _through_proxy(timeout_s=0.5, session_timeout_s=1.0) as link:
        assert link.dcs.session().timeout_s == pytest.approx(1.0)
        before = await _held_write(link)
        for _ in range(100):  # the held one times out on the server (1 s)
            if link.server.open_sessions() == 1:
                break
            await asyncio.sleep(0.05)
        assert link.server.open_sessions() == 1
        await link.proxy.links[0].release()
        await asyncio.sleep(0.2)  # the server's answer to it: a refusal
        assert link.plant.value("TIC-101.OP") == pytest.approx(before)


async def test_a_slow_but_working_link_stays_connected() -> None:
    """0.6 s each way (1.2 s round trip): with the plan's default probe (every 5 s, 5 s to
    answer) the connection stands and reads go through; asyncua's default (1 s, 1 s)
    dropped it within two seconds and every reconnect after."""
    async with _through_proxy() as link:
        link.proxy.set_latency(0.6)
        await asyncio.sleep(2.0)  # two of asyncua's default probe intervals
        value = (await link.dcs.read(["TIC-101.OP"]))["TIC-101.OP"]
        assert value.good
        assert not link.dcs.lost.is_set()
        assert link.dcs.session().epoch == 1


async def test_the_end_of_a_connection_given_up_does_not_mark_the_new_one_lost() -> None:
    """The old client's lost-connection callback, fired after the reconnect (its socket
    closing, its probe timing out), says nothing of the new connection: before, it set
    ``lost`` and the recorder reconnected again at the next scan."""
    async with _through_proxy(timeout_s=1.0) as link:
        old = link.dcs._client
        assert old is not None
        await _held_write(link)
        callback = old.connection_lost_callback
        assert callback is not None
        await callback(ConnectionError("the old socket closed"))
        assert not link.dcs.lost.is_set()
