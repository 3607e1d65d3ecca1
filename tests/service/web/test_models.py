"""The Models view in Chromium: the model matrix of a run (a zeroed cell grey, saying why;
each cell its curve with its band, gain with units, deadtime and grade, a link to its run
and to its model's row); an engineer approves a model for use (its row then says current,
by whom), and the matrix of the approved models takes it; each model linked to its run,
the lag change in its drift; an operator has no Approve button."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
from playwright.async_api import Browser, expect

from agent.identify.models import ProcessModel
from agent.service.db import default_url
from agent.service.users import Role

from ...run.harness import open_loop_plant
from ..catalog_seed import Fitted, seed_run
from ..harness import PLAN, service
from .test_page import _shot, _signed_in

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

TIC, OP, O2 = "TIC-101.PV", "TIC-101.OP", "AIC-103.PV"


async def test_the_model_matrix_and_approving_a_model(tmp_path: Path, browser: Browser) -> None:
    """Run r1's matrix: the O2 cell grey (grade D, zeroed), the TIC cell its curve, band,
    K 2 degC/%, θ 60 s, grade A, linked to run r1 and to its model's row; approving r2's
    TIC model in the table makes it current, and the approved models' matrix shows it."""
    async with service(tmp_path, default_url(tmp_path / "db"), open_loop_plant()) as api:
        await api.user("eng", Role.ENGINEER)
        await api.user("op", Role.OPERATOR)

        def seed(session: Any) -> list[int]:
            first = seed_run(
                session,
                "r1",
                [Fitted(TIC, OP, ProcessModel("fopdt", 2.0, 60.0, 90.0)),
                 Fitted(O2, OP, ProcessModel("fopdt", -0.05, 30.0, 400.0), "D")],
            )  # fmt: skip
            newer = Fitted(TIC, OP, ProcessModel("fopdt", 2.1, 60.0, 95.0))
            return first + seed_run(session, "r2", [newer], hour=1)

        tic1, o2, tic2 = await api.served.service.db.run(seed)
        page = await _signed_in(browser, api, "eng")
        # the plans view drawn first: a hash change while it loads would draw both
        await expect(page.locator(f'[data-plan="{PLAN}"]')).to_be_visible()
        await page.goto(api.served.url + "/#/models/run=r1")
        zeroed = page.locator(f'table.matrix td.cell[data-cv="{O2}"]')
        await expect(zeroed).to_have_class(re.compile(r"\bzeroed\b"))
        await expect(zeroed).to_contain_text("zeroed: grade D")
        grey = await zeroed.evaluate("el => getComputedStyle(el).backgroundColor")
        assert grey == "rgb(238, 240, 242)"
        used = page.locator(f'table.matrix td.cell[data-cv="{TIC}"]')
        await expect(used).not_to_have_class(re.compile(r"\bzeroed\b"))
        await expect(used).to_contain_text("K 2 degC/%")
        await expect(used).to_contain_text("θ 60 s")
        await expect(used).to_contain_text("grade A")
        assert await used.locator("svg polygon.band").count() == 1
        assert await zeroed.locator("svg polygon.band").count() == 0
        await _shot(page, "models-matrix")
        await used.get_by_role("button", name=f"model {tic1}").click()
        await expect(page.locator(f"tr#model-{tic1}")).to_have_class(re.compile("picked"))

        # each model linked to its run; the drift says the lag change
        row2 = page.locator(f"tr#model-{tic2}")
        await expect(row2.locator("a.run-link")).to_have_attribute("href", "#/run/r2")
        await expect(row2).to_contain_text(f"lag 5 s (from model {tic1})")
        await expect(page.locator(f"tr#model-{o2}")).to_contain_text("not approved")

        await row2.get_by_role("button", name="Approve for use").click()
        await expect(page.locator(f"tr#model-{tic2}")).to_contain_text("current, approved by eng")
        await page.goto(api.served.url + "/#/models/instance=unit-a")
        cells = page.locator("table.matrix td.cell")
        await expect(cells).to_have_count(1)
        await expect(cells.first).to_have_attribute("data-model", str(tic2))
        await expect(page.locator(".left-out")).to_contain_text(f"{O2}/{OP}: no current approved")
        await cells.first.get_by_role("link", name="run r2").click()
        await expect(page).to_have_url(re.compile(r"#/run/r2$"))

        viewer = await _signed_in(browser, api, "op")
        await expect(viewer.locator(f'[data-plan="{PLAN}"]')).to_be_visible()
        await viewer.goto(api.served.url + "/#/models/run=r1")
        await expect(viewer.locator("table.matrix td.cell").first).to_be_visible()
        assert await viewer.get_by_role("button", name="Approve for use").count() == 0
