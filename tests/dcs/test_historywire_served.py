"""The served plant's history read through the fast decoding: the same arrays asyncua's
decoding gives, every reply decoded off the wire (none left to asyncua), continuation
points followed (the server pages at 1,000 values)."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import agent.dcs.history as history
from agent.dcs import historywire
from agent.dcs.reading import samples_of
from agent.sim import Plant, load_plant_file

from ..conftest import SERVER_TIMEOUT
from ..run.harness import rig

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]

ROOT = Path(__file__).resolve().parents[2]


async def test_a_served_history_is_decoded_off_the_wire_as_asyncua_decodes_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Three hours of the rig's PV and OP (3,600 values a tag at 3 s, four pages): the fast
    decoding's arrays equal ``samples_of`` of asyncua's DataValues, and it declined
    none of the replies."""
    spec = load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml")
    plant = Plant(spec.model_copy(update={"seed": 3}))
    start = plant.now
    for k in range(12):
        plant.write("TIC-601.OP", 50.0 + (3.0 if k % 2 else -3.0))
        plant.advance(900.0)
    end = plant.now
    decoded: list[bool] = []
    real = historywire.decode

    def spy(data: bytes) -> Any:
        got = real(data)
        decoded.append(got is not None)
        return got

    monkeypatch.setattr(history, "decode", spy)
    async with asyncio.timeout(SERVER_TIMEOUT), rig(plant, history_page=1_000) as r:
        for tag in ("TIC-601.PV", "TIC-601.OP"):
            ours = await r.dcs.history_samples(tag, start, end)
            theirs = samples_of(await r.dcs._raw_history(tag, start, end))
            assert len(ours) >= 3_600
            np.testing.assert_array_equal(ours.times, theirs.times)
            np.testing.assert_array_equal(ours.values, theirs.values)
            np.testing.assert_array_equal(ours.good, theirs.good)
    assert len(decoded) >= 8, decoded  # four pages a tag
    assert all(decoded), decoded  # none declined
