"""A run's results an engineer can sign off: every file of its directory offered — an
aborted run's data and journal too (it offered none) — each saved as ``<run id>-<file>``
(they were all ``data.csv``, ``models.json``, …); the API lists them."""

from __future__ import annotations

from pathlib import Path

import pytest
from playwright.async_api import Browser, expect

from agent.service.db import default_url
from agent.service.users import Role

from ...run.harness import open_loop_plant
from ..harness import PLAN, service
from .test_page import RUN_S, _approve, _password, _signed_in

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


async def test_an_aborted_run_offers_its_files_each_named_by_the_run(
    tmp_path: Path, browser: Browser
) -> None:
    """STOP mid-test: the page offers the run's data, journal, plan and the rest (no
    models: none were fitted), each saved under the run's id; the API lists the same
    files with their sizes and serves each with that name."""
    async with service(tmp_path, default_url(tmp_path / "db"), open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        page = await _signed_in(browser, api, "op")
        await _approve(page, _password("op"))
        await page.locator(f'[data-plan="{PLAN}"]').get_by_role("button", name="Start").click()
        await page.wait_for_function(
            "() => Number(document.querySelector('#run-progress')?.dataset.moves) >= 1",
            timeout=RUN_S,
        )
        run_id = page.url.rsplit("/", 1)[-1]
        await page.get_by_role("button", name="STOP").click()
        await expect(page.locator("#run-state")).to_have_text("ABORTED", timeout=RUN_S)
        files = page.locator("#run-files")
        for name in ("data.csv", "journal.jsonl", "plan.json"):
            button = files.locator(f'[data-file="{run_id}-{name}"]')
            await expect(button).to_have_text(f"Download {name}")
        async with page.expect_download() as saved:
            await files.locator(f'[data-file="{run_id}-data.csv"]').click()
        assert (await saved.value).suggested_filename == f"{run_id}-data.csv"
        assert await files.locator('[data-file$="-models.json"]').count() == 0

        listed = (await api.http.get(f"/api/v1/runs/{run_id}/files", headers=op)).json()
        names = [f["name"] for f in listed]
        assert {"data.csv", "journal.jsonl", "plan.json"} <= set(names)
        assert "models.json" not in names
        assert all(f["bytes"] > 0 for f in listed)
        r = await api.http.get(f"/api/v1/runs/{run_id}/files/journal.jsonl", headers=op)
        assert r.headers["content-disposition"] == f'inline; filename="{run_id}-journal.jsonl"'
