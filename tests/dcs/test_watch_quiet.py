"""A watch of nodes that stand still: the subscription stays the one made, however long
nothing changes, and still shows the next change.

asyncua (2.1) re-creates a subscription that sent no publish for
``max(1.5 * interval * keep-alive, 1 s)``; the watch asks for a publishing interval of
0, which asyncua's server keeps, publishing on a change only and sending no keep-alive,
so before this every quiet second of a test tore the subscription down and rebuilt it
(the log said "Subscription 78 is stale; recreating" seven times in a 15 s test).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import pytest

from agent.dcs.client import DcsClient
from agent.dcs.watch import Watch
from agent.sim import Mode, SimServer

from ..conftest import SERVER_TIMEOUT, free_port
from ..run.harness import open_loop_plant

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]

WATCHED = ["TIC-101.MODE", "TIC-101.OP"]


@asynccontextmanager
async def _served() -> AsyncIterator[tuple[SimServer, DcsClient]]:
    server = SimServer(open_loop_plant(0.0), port=free_port(), lockstep=True, allow_insecure=True)
    await server.start()
    try:
        dcs = DcsClient(server.endpoint, "urn:stepagent:sim", policy="None", mode="None")
        await dcs.connect()
        try:
            yield server, dcs
        finally:
            await dcs.close()
    finally:
        await server.stop()


async def test_a_quiet_subscription_is_kept_and_still_shows_the_next_change() -> None:
    """No publish for a minute (as asyncua's clock sees it): asyncua's rule calls the
    subscription stale, but its watchdog, the one thing in asyncua that acts on that
    rule (a session without auto-reconnect), is not running on the DCS's session; the
    subscription is the one made, and an operator's mode change arrives through it."""
    async with asyncio.timeout(SERVER_TIMEOUT), _served() as (server, dcs):
        watch = Watch(dcs, WATCHED, timeout_s=2.0)
        read = await dcs.read(WATCHED)
        when = next(r.source_time for r in read.values() if r.source_time is not None)
        await watch.start(when)
        await watch.changes(when, read)  # caught up: the first publish has come
        sub = watch._sub  # the watch's own subscription, looked at from outside
        assert sub is not None
        made = sub.subscription_id
        sub.last_publish_at = time.monotonic() - 60.0
        assert sub.is_stale(1.5)  # asyncua's rule, as its watchdog applies it
        session = dcs._client  # the session's asyncua client, looked at from outside
        assert session is not None
        watchdog = session._stale_watchdog_task
        assert watchdog is None or watchdog.done()
        await server.set_mode_as_operator("TIC-101", Mode.AUTO)
        read = await dcs.read(WATCHED)
        changes = await watch.changes(when, read)
        assert sub.subscription_id == made
        assert sub._recreate_count == 0
    modes = [c.reading.value for c in changes if c.tag == "TIC-101.MODE"]
    assert modes[-1:] == [float(Mode.AUTO)], changes
