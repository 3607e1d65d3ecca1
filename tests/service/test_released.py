"""A service served and stopped in a test process leaves nothing of itself alive: the
suite serves hundreds, and what one keeps every full collection walks again."""

from __future__ import annotations

import asyncio
import gc
from pathlib import Path

import pytest
from asyncua.server.address_space import AddressSpace

from agent.service.db import default_url

from ..conftest import release_served_apps
from ..run.harness import open_loop_plant
from .harness import service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


def _alive() -> int:
    """The OPC UA address spaces alive, after the apps served so far are forgotten
    (frozen ones too: the tests' heap is frozen between tests, tests/conftest.py)."""
    release_served_apps()
    gc.unfreeze()
    gc.collect()
    return sum(isinstance(o, AddressSpace) for o in gc.get_objects())


async def _served_once(here: Path) -> None:
    """A service served, asked for its health, stopped (nothing of it kept here)."""
    plant = open_loop_plant(60.0)
    async with asyncio.timeout(60), service(here, default_url(here), plant) as api:
        assert (await api.http.get("/api/v1/health")).status_code == 200


async def test_a_stopped_service_leaves_no_address_space_alive(tmp_path: Path) -> None:
    """Two services served and stopped one after the other: afterwards, no more address
    spaces are alive than before (each is 130,000 objects)."""
    before = _alive()
    for k in range(2):
        await _served_once(tmp_path / str(k))
    for _ in range(3):  # the server's closing callbacks, queued in this loop, run
        await asyncio.sleep(0)
    assert _alive() <= before
