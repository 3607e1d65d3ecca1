"""A chunked history read whose connection drops between two windows reconnects and reads
on: the windows it yields are those a read without the drop gives. Before, the read (a
month's discovery, twenty minutes in) failed with "history read failed (client is
disconnected)"."""

from __future__ import annotations

import asyncio
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest

from agent.records import Samples
from agent.sim import Plant, load_plant_file

from ..conftest import SERVER_TIMEOUT
from ..run.harness import rig

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]

ROOT = Path(__file__).resolve().parents[2]
TAG = "TIC-601.PV"


async def test_a_chunked_history_read_reconnects_when_its_link_drops_and_reads_on() -> None:
    """Two hours of the rig's PV read in half-hour windows through a proxy; the link is
    reset after the first window: the read reconnects (a second session), and its four
    windows are those of the same read without the drop."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml"))
    start = plant.now + timedelta(seconds=60)
    for k in range(8):
        plant.write("TIC-601.OP", 50.0 + (3.0 if k % 2 else -3.0))
        plant.advance(900.0)
    end = start + timedelta(hours=2)
    async with (
        asyncio.timeout(SERVER_TIMEOUT),
        rig(plant, proxied=True, timing={"timeout_s": 2.0}) as r,
    ):
        assert r.proxy is not None
        undisturbed = [w async for w in r.dcs.history_chunks(TAG, start, end, 1800.0)]
        windows: list[Samples] = []
        async for window in r.dcs.history_chunks(TAG, start, end, 1800.0):
            windows.append(window)
            if len(windows) == 1:
                await r.proxy.links[0].reset()  # the link drops
        assert r.dcs.session().epoch == 2  # reconnected once
    assert len(windows) == len(undisturbed) == 4
    for got, expected in zip(windows, undisturbed, strict=True):
        np.testing.assert_array_equal(got.times, expected.times)
        np.testing.assert_array_equal(got.values, expected.values)
        np.testing.assert_array_equal(got.good, expected.good)
