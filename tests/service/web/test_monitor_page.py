"""The model matrix in Chromium shows the monitoring's latest verdict of each cell's model:
``drifting`` with its figure, in red; ``holds`` as such (issue 28)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from playwright.async_api import Browser, expect

from agent.identify.models import ProcessModel
from agent.service.db import default_url
from agent.service.model_use import approve_model
from agent.service.schema import MonitorRow
from agent.service.users import Role

from ...run.harness import open_loop_plant
from ..catalog_seed import T0, Fitted, seed_run
from ..harness import PLAN, service
from .test_page import _signed_in

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

TIC, OP, FEED = "TIC-101.PV", "TIC-101.OP", "FI-102.PV"
FIGURE = "gain 2.4 ±0.01 preferred, 1.2 times the model's 2"


def _judged(model_id: int, verdict: str, figure: str) -> MonitorRow:
    return MonitorRow(
        instance="unit-a", model_id=model_id, window_start=T0, window_end=T0,
        checked_by="monitor", verdict=verdict, check={"excited": True},
        state={"verdict": verdict, "differing": 3, "agreeing": 0, "quiet": 0, "figure": figure},
    )  # fmt: skip


async def test_the_matrix_shows_each_models_verdict(tmp_path: Path, browser: Browser) -> None:
    """Two approved models, one judged drifting and one holding: the drifting cell says so
    with the preferred gain, in red; the other says it holds."""
    async with service(tmp_path, default_url(tmp_path / "db"), open_loop_plant(60.0)) as api:
        await api.user("eng", Role.ENGINEER)

        def seed(session: Any) -> list[int]:
            ids = seed_run(
                session, "r1",
                [Fitted(TIC, OP, ProcessModel("fopdt", 2.0, 267.0, 186.0)),
                 Fitted(TIC, FEED, ProcessModel("fopdt", -0.5, 120.0, 240.0))],
            )  # fmt: skip
            for i in ids:
                approve_model(session, i, "eng", T0)
            session.add_all([_judged(ids[0], "drifting", FIGURE), _judged(ids[1], "holds", "")])
            return ids

        op_id, feed_id = await api.served.service.db.run(seed)
        page = await _signed_in(browser, api, "eng")
        await expect(page.locator(f'[data-plan="{PLAN}"]')).to_be_visible()
        await page.goto(api.served.url + "/#/models/instance=unit-a")
        drifting = page.locator(f'table.matrix td.cell[data-model="{op_id}"] .cell-monitor')
        await expect(drifting).to_have_text(f"monitor: drifting: {FIGURE}")
        red = await drifting.evaluate("el => getComputedStyle(el).color")
        assert red == "rgb(176, 0, 32)"
        holds = page.locator(f'table.matrix td.cell[data-model="{feed_id}"] .cell-monitor')
        await expect(holds).to_have_text("monitor: holds")
