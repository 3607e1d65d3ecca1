"""A run's trends in the page (uPlot, from GET /runs/{id}/trend) and what happens next:
after a reload mid-run the trend's first point is the baseline's start (the page drew
only what it had seen since the reload); the next and last moves, plant time and who
started it shown; once ABORTED no time left and no next move (it still said "min left");
the aborted run opened from Runs shows its whole trend with the return marked (it
showed empty boxes); uPlot served from the package, nothing from another origin."""

from __future__ import annotations

import csv
import re
from datetime import datetime
from pathlib import Path

import pytest
from playwright.async_api import Browser, Page, expect

from agent.service.db import default_url
from agent.service.users import Role

from ...run.harness import open_loop_plant
from ..harness import config_dir, service
from ..test_trend import _running
from .test_page import RUN_S, _shot, _signed_in

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


def _first_time(run_dir: str) -> datetime:
    with (Path(run_dir) / "data.csv").open(encoding="utf-8") as f:
        return datetime.fromisoformat(next(csv.DictReader(f))["time"])


async def _first_point(page: Page, chart: str) -> datetime:
    figure = page.locator(f'figure[data-chart="{chart}"]')
    await expect(figure).to_be_attached(timeout=RUN_S)  # a read of the record, under load
    first = await figure.get_attribute("data-first")
    assert first is not None
    return datetime.fromisoformat(first.replace("Z", "+00:00"))


async def test_a_reload_mid_run_then_its_stop_then_the_run_from_runs(
    tmp_path: Path, browser: Browser
) -> None:
    """Reloaded mid-run: each chart's first point is data.csv's first row (the baseline's
    start), the next move, the last, plant time and the starter shown. STOP: ABORTED,
    no "left" and no next move. Opened again from Runs: the trend from the same start,
    the OP's return marked with the value it went back to."""
    plant = open_loop_plant()
    long = config_dir(tmp_path, max_duration_s=21600.0)  # it cannot end before its STOP
    async with service(tmp_path, default_url(tmp_path / "db"), plant, config=long) as api:
        op = await api.user("op", Role.OPERATOR)
        run_id = await _running(api, op, 2)
        page = await _signed_in(browser, api, "op")
        asked: list[str] = []
        page.on("request", lambda r: asked.append(r.url))
        await page.goto(f"{api.served.url}/#/run/{run_id}")
        await expect(page.locator("#run-state")).to_have_text("RUNNING")
        await page.reload()
        start = _first_time((await api.run(run_id, op))["run_dir"])
        for chart in ("TIC-101.OP", "TIC-101.PV", "AIC-103.PV"):
            assert await _first_point(page, chart) == start, chart
        heater = page.locator('figure[data-chart="TIC-101.PV"] figcaption')
        await expect(heater).to_contain_text("TIC-101.PV (CV)")
        await expect(heater).to_contain_text("limits 320 °C .. 380 °C")
        await expect(page.locator('figure[data-chart="TIC-101.OP"]')).to_contain_text("moves")
        await expect(page.locator("#run-next-move")).to_contain_text(
            re.compile(r"next move TIC-101\.OP to [\d.]+ at \d\d:\d\d:\d\d UTC")
        )
        await expect(page.locator("#run-last-move")).to_contain_text("last move TIC-101.OP to")
        await expect(page.locator("#run-now")).to_contain_text("Plant time 05/01/2026")
        await expect(page.locator("#run-started")).to_contain_text("07:00:00 UTC")
        await expect(page.locator("#run-started")).to_contain_text("by op (manual)")
        await expect(page.locator("#run-progress")).to_contain_text("left")
        await _shot(page, "run-trend-live")

        await page.get_by_role("button", name="STOP").click()
        await expect(page.locator("#run-state")).to_have_text("ABORTED", timeout=RUN_S)
        await expect(page.locator("#run-progress")).not_to_contain_text("left")
        await expect(page.locator("#run-next-move")).to_have_count(0)
        await expect(page.locator("#run-last-move")).to_be_visible()

        await page.get_by_role("link", name="Runs").click()
        await page.locator("table.runs").get_by_role("link", name=run_id[:8]).click()
        await expect(page.locator("#run-state")).to_have_text("ABORTED")
        op_chart = page.locator('figure[data-chart="TIC-101.OP"]')
        await expect(op_chart).not_to_have_attribute("data-return", "")
        await expect(op_chart.locator("figcaption")).to_contain_text(
            re.compile(r"returned to 50\.0\d* % at \d\d:\d\d:\d\d UTC")
        )
        assert await _first_point(page, "TIC-101.OP") == start
        await expect(page.locator("#run-progress")).not_to_contain_text("left")
        await _shot(page, "run-trend-aborted")
    # uPlot from the package: nothing asked of another origin
    assert f"{api.served.url}/web/vendor/uplot/uPlot.esm.js" in asked
    assert [u for u in asked if not u.startswith((api.served.url, "blob:", "data:"))] == []
