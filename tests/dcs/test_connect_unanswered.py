"""A connect to a server that takes the connection and never answers: refused in one
clear sentence, its socket let go. (A connect a STOP gives up: tests/service's
test_stop_starting.)"""

from __future__ import annotations

import asyncio

import pytest

from agent.dcs.client import DcsClient
from agent.errors import TransportError

from .silent import Silent

pytestmark = pytest.mark.asyncio


def _client(endpoint: str, timeout_s: float) -> DcsClient:
    """A client of ``endpoint`` (no security, ``timeout_s``)."""
    return DcsClient(endpoint, "urn:stepagent:sim", policy="None", mode="None", timeout_s=timeout_s)


async def test_an_unanswered_connect_says_it_timed_out() -> None:
    """The server's silence past the timeout: 'cannot connect (timed out)', not '()'."""
    async with asyncio.timeout(10), Silent() as silent:
        dcs = _client(silent.endpoint, 0.2)
        with pytest.raises(TransportError, match=r"cannot connect \(timed out\)$"):
            await dcs.connect()
        await silent.closed.wait()
