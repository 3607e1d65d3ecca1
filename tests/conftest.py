"""Fixtures and helpers shared by every test package."""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import AsyncIterator

from hypothesis import settings

from agent.sim import SimServer

SERVER_TIMEOUT = 60.0  # s, to start or stop a simulated server


def free_port() -> int:
    """A TCP port on the loopback address that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


async def serving(srv: SimServer) -> AsyncIterator[SimServer]:
    """Start a simulated server, hand it over, stop it; each step under a timeout."""
    async with asyncio.timeout(SERVER_TIMEOUT):
        await srv.start()
    try:
        yield srv
    finally:
        async with asyncio.timeout(SERVER_TIMEOUT):
            await srv.stop()


# Property tests are deterministic by default (the same examples every run, no example
# database); STEPAGENT_HYPOTHESIS=explore searches afresh, e.g. before a release.
settings.register_profile("deterministic", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("STEPAGENT_HYPOTHESIS", "deterministic"))
