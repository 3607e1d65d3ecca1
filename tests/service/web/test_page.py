"""The operator's page against the service and the lockstep simulated heater: sign in,
approve with the password (a wrong one refused in a sentence), start, watch to DONE, the
results; STOP mid-test with the MV shown returned and verified on the plant; a viewer
without the buttons, refused by the API as well. Screenshots go to tests/screenshots/."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from playwright.async_api import Browser, Page, expect

from agent.service.db import default_url
from agent.service.users import Role

from ...run.harness import open_loop_plant
from ..harness import PLAN, Api, config_dir, service
from .conftest import SCREENSHOTS

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

RUN_S = 90_000  # ms a lockstep test may take to reach its end in the page


def _password(name: str) -> str:
    return f"{name} has a long password"  # as the service harness makes users


async def _signed_in(browser: Browser, api: Api, name: str, width: int = 1280) -> Page:
    page = await browser.new_page(viewport={"width": width, "height": 800})
    page.set_default_timeout(30_000)
    served = await page.goto(api.served.url + "/")
    assert served is not None
    assert "default-src 'self'" in served.headers["content-security-policy"]  # nothing else
    await page.get_by_label("User").fill(name)
    await page.get_by_label("Password", exact=True).fill(_password(name))
    await page.get_by_role("button", name="Sign in").click()
    await expect(page.locator("#who")).to_contain_text(name)
    return page


async def _shot(page: Page, name: str) -> None:
    SCREENSHOTS.mkdir(exist_ok=True)
    await page.screenshot(path=str(SCREENSHOTS / f"{name}.png"), full_page=True)


async def _width(page: Page) -> int:
    """How wide the page is laid out, px (wider than its viewport: it scrolls sideways)."""
    return int(await page.evaluate("document.scrollingElement.scrollWidth"))


async def _approve(page: Page, password: str) -> None:
    card = page.locator(f'[data-plan="{PLAN}"]')
    await card.get_by_role("button", name="Approve").click()
    await page.get_by_label("Your password, as your signature").fill(password)
    await page.get_by_role("button", name="Sign and approve").click()


#: The whole job's plan ends early once its models are good enough, and relieves the
#: outlet temperature at soft limits: the page shows both, and each refit's verdict.
STOP_WHEN = {"gain_ci95_rel": 0.10, "dynamics_ci95_rel": 0.25, "refit_every_s": 300.0}
CVS = [
    {"tag": "TIC-101.PV", "low": 320.0, "high": 380.0, "soft_low": 335.0, "soft_high": 365.0},
    {"tag": "AIC-103.PV", "low": 1.5, "high": 6.0},
]


async def test_approve_start_watch_to_done_and_read_the_results(
    tmp_path: Path, browser: Browser
) -> None:
    """The whole job from the page, and each page's screenshot (desktop and phone); the
    plan with a stop_when and soft limits, each refit's verdict shown as the test runs;
    on a phone, no page (plans, runs, the run, models, schedules) wider than 390 px."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    config = config_dir(tmp_path, stop_when=STOP_WHEN, cvs=CVS)
    async with service(tmp_path, default_url(tmp_path / "db"), plant, config=config) as api:
        await api.user("op", Role.OPERATOR)
        page = await _signed_in(browser, api, "op")
        card = page.locator(f'[data-plan="{PLAN}"]')
        await expect(card).to_contain_text("TIC-101.OP")
        await expect(card).to_contain_text("40 .. 60")
        await expect(card).to_contain_text("335 .. 365")  # relieve outside
        await expect(card.locator(".stop-when")).to_contain_text(
            "Ends early once every gain is within ±10 % and every response within ±25 %"
        )
        await expect(card.locator(".stop-when")).to_contain_text(
            "judged on the record left once the MVs are back and the plant has settled"
        )
        await expect(card).to_contain_text("Not checked yet.")
        await card.get_by_role("button", name="Check now").click()
        go = "GO: the plant may be tested"
        await expect(card.locator(".gate")).to_contain_text(go, timeout=60_000)
        await page.reload()  # the last gate result is the plan's, not the page's
        await expect(card.locator(".gate")).to_contain_text("Last check (")
        await expect(card.locator(".gate")).to_contain_text(go)
        await _shot(page, "plans")

        await _approve(page, "not my password")
        await expect(page.locator("#approve-error")).to_have_text(
            "the password is not op's: the approval was not signed"
        )
        await page.get_by_role("button", name="Cancel").click()
        sha = api.served.service.plans.get(PLAN).file_sha256
        await card.get_by_role("button", name="Approve").click()
        await expect(page.locator("#approve-what")).to_contain_text(sha)
        await _shot(page, "approve")
        await page.get_by_role("button", name="Cancel").click()
        await _approve(page, _password("op"))
        await expect(card.locator(".approved")).to_contain_text("(manual) signed by op")

        await card.get_by_role("button", name="Start").click()
        await expect(page.locator("#run-progress")).to_contain_text("move", timeout=RUN_S)
        chart = page.locator('figure[data-chart="TIC-101.PV"]')
        await expect(chart.locator("canvas")).to_be_attached(timeout=RUN_S)  # drawn by uPlot
        await expect(page.locator("main")).to_contain_text("320 .. 380 (soft 335 .. 365)")
        heater = page.get_by_role("img", name="trend of TIC-101.PV", exact=False)
        await expect(heater).to_be_attached()  # the chart named by what it shows
        await expect(chart).to_have_attribute("data-soft-limits", "335 .. 365")
        await expect(chart.locator("figcaption")).to_contain_text("(soft 335 .. 365)")
        refit = page.locator("#run-model")
        await expect(refit).to_contain_text("TIC-101.PV / TIC-101.OP", timeout=RUN_S)
        await expect(refit).to_contain_text("AIC-103.OP / TIC-101.OP")  # AIC-103 in AUTO
        await _shot(page, "run-live")
        await expect(page.locator("#run-state")).to_have_text("DONE", timeout=RUN_S)
        run_id = page.url.rsplit("/", 1)[-1]
        # it ended on the models, before its planned end, the last verdict on the page
        await expect(refit).to_contain_text("Models good enough: the test ends.")
        # the verdict that ended it counted the return: its predicted figures shown
        await expect(refit.locator("td.returned").first).to_contain_text("%")
        await expect(page.locator("#returns")).to_contain_text("TIC-101.OP: returned")
        models = page.locator("table.models")
        await expect(models).to_contain_text("TIC-101.PV / TIC-101.OP")
        # Every parameter with its interval; the ungraded PV said so in words.
        deadtime = models.locator("tbody tr").first.locator("td").nth(3)
        await expect(deadtime).to_contain_text(re.compile(r"\[[-\d.]+, [-\d.]+\]"))
        await expect(models).to_contain_text("not graded (see warnings)")
        report = page.locator("img.report")
        await expect(report).to_be_visible()
        await report.click()  # enlarged to its own size, and back
        await expect(report).to_have_class(re.compile("enlarged"))
        await report.click()
        await expect(report).not_to_have_class(re.compile("enlarged"))
        await _shot(page, "run-done")

        # each view's table by its own class: a bare "main table" can still match the run
        # view's two tables before the hash change replaces them, and a strict-mode
        # violation is not retried
        await page.get_by_role("link", name="Models").click()
        await expect(page.locator("table.catalog")).to_contain_text("first of its pair")
        await expect(page.locator("table.catalog .plan-id").first).to_have_text(PLAN)
        await expect(page.locator("table.catalog .plan-title").first).to_have_text(
            "TIC-101 open loop"
        )
        await _shot(page, "models")
        await page.get_by_role("link", name="Runs").click()
        await expect(page.locator("table.runs")).to_contain_text("DONE")
        await page.get_by_role("link", name="Schedules").click()
        await expect(page.get_by_role("heading", name="Schedules")).to_be_visible()
        assert await page.get_by_role("button", name="Add schedule").count() == 0  # engineer's

        phone = await _signed_in(browser, api, "op", width=390)
        await expect(phone.locator(f'[data-plan="{PLAN}"]')).to_be_visible()
        widths = {"plans": await _width(phone)}
        await _shot(phone, "plans-phone")
        for view, shown in (
            ("runs", "table.runs"),
            (f"run/{run_id}", "table.models"),
            ("models", "table.catalog"),
            ("schedules", "table.schedules"),
        ):
            await phone.goto(f"{api.served.url}/#/{view}")
            await expect(phone.locator(shown)).to_be_visible()
            widths[view.split("/")[0]] = await _width(phone)
            await _shot(phone, f"{view.split('/')[0]}-phone")
    # nothing wider than the phone: the tables reflow into cards
    assert widths == dict.fromkeys(("plans", "runs", "run", "models", "schedules"), 390), widths
    assert plant.value("TIC-101.OP") == pytest.approx(op0)


async def test_stop_mid_test_shows_the_mv_returned(tmp_path: Path, browser: Browser) -> None:
    """On a phone (390 px): STOP stays in view scrolled to the page's bottom, nothing is
    wider than the phone, the tab says the run's state. STOP after three moves or more:
    the run ends ABORTED, the page says by whom (an
    operator's STOP, by op) and shows the OP returned, and the plant has it at its value
    before the test."""
    plant = open_loop_plant()
    op0 = plant.value("TIC-101.OP")
    async with service(tmp_path, default_url(tmp_path / "db"), plant) as api:
        await api.user("op", Role.OPERATOR)
        page = await _signed_in(browser, api, "op", width=390)  # on a phone
        await _approve(page, _password("op"))
        await expect(page.locator(".approved")).to_be_visible()
        await page.locator(f'[data-plan="{PLAN}"]').get_by_role("button", name="Start").click()
        await page.wait_for_function(  # the page may skip a progress line, not a move count
            "() => Number(document.querySelector('#run-progress')?.dataset.moves) >= 3",
            timeout=RUN_S,
        )
        await page.evaluate("window.scrollTo(0, document.body.scrollHeight)")
        await expect(page.get_by_role("button", name="STOP")).to_be_in_viewport()  # sticky
        assert await page.evaluate("window.scrollY") > 0  # scrolled: the page is longer
        assert await _width(page) == 390
        await expect(page).to_have_title(re.compile(r"^Run \w{8} RUNNING — stepagent$"))
        await page.get_by_role("button", name="STOP").click()
        await expect(page.locator("#run-state")).to_have_text("ABORTED", timeout=RUN_S)
        await expect(page.locator("#run-cause")).to_have_text(" (cause: an operator's STOP)")
        await expect(page.get_by_text("ABORTED — STOP by op")).to_be_visible()
        await expect(page.locator("#returns")).to_contain_text("TIC-101.OP: returned")
        await expect(page.locator("#run-state")).to_be_visible()
        assert await page.get_by_role("button", name="STOP").count() == 0
        await _shot(page, "run-stopped")
    assert plant.value("TIC-101.OP") == pytest.approx(op0)


async def test_a_viewer_has_no_buttons_and_the_api_refuses_them_too(
    tmp_path: Path, browser: Browser
) -> None:
    """No Approve, Start or STOP for a viewer; the same requests from the page's session
    are refused (403) by the API."""
    plant = open_loop_plant()
    async with service(tmp_path, default_url(tmp_path / "db"), plant) as api:
        op = await api.user("op", Role.OPERATOR)
        await api.user("view", Role.VIEWER)
        await api.approve(op)
        run_id = (await api.start(op)).json()["id"]
        page = await _signed_in(browser, api, "view")
        card = page.locator(f'[data-plan="{PLAN}"]')
        await expect(card).to_contain_text("TIC-101.OP")
        for name in ("Approve", "Start", "Check now"):
            assert await card.get_by_role("button", name=name).count() == 0, name
        await page.goto(f"{api.served.url}/#/run/{run_id}")
        await expect(page.locator("#run-state")).to_be_visible()
        assert await page.get_by_role("button", name="STOP").count() == 0
        refused = await page.evaluate(
            """async ([plan, run]) => {
                const token = JSON.parse(sessionStorage.getItem("stepagent")).token;
                const headers = {Authorization: `Bearer ${token}`,
                                 "Content-Type": "application/json"};
                const post = (path, body) => fetch(path, {method: "POST", headers,
                                                          body: JSON.stringify(body)});
                return [
                  (await post(`/api/v1/plans/${plan}/approvals`,
                              {valid_for_h: 1, password: "view has a long password"})).status,
                  (await post("/api/v1/runs", {plan})).status,
                  (await post(`/api/v1/runs/${run}/stop`, {})).status,
                ];
            }""",
            [PLAN, run_id],
        )
        assert refused == [403, 403, 403]
        await api.stop(run_id, op)


async def test_a_standing_approval_then_a_schedule_added_and_removed(
    tmp_path: Path, browser: Browser
) -> None:
    """The operator signs a standing approval (dates and run count) in the page; an
    engineer, signing in by keyboard alone, adds a schedule under it, sees its next fire
    and window, and removes it."""
    plant = open_loop_plant()
    async with service(tmp_path, default_url(tmp_path / "db"), plant) as api:
        await api.user("op", Role.OPERATOR)
        await api.user("eng", Role.ENGINEER)
        page = await _signed_in(browser, api, "op")
        card = page.locator(f'[data-plan="{PLAN}"]')
        await card.get_by_role("button", name="Approve").click()
        await page.get_by_label("scheduled runs from").check()
        await page.get_by_label("from", exact=True).fill("2026-01-04T00:00")
        await page.get_by_label("until", exact=True).fill("2026-01-12T00:00")
        await page.get_by_label("runs at most").fill("3")
        await page.get_by_label("Your password, as your signature").fill(_password("op"))
        await page.get_by_role("button", name="Sign and approve").click()
        approved = card.locator(".approved")
        await expect(approved).to_contain_text("(standing) signed by op")
        await expect(approved).to_contain_text("at most 3 scheduled runs")
        approval_id = (await approved.inner_text()).split()[1]

        eng = await browser.new_page(viewport={"width": 1280, "height": 800})
        eng.set_default_timeout(30_000)
        await eng.goto(api.served.url + "/")
        await expect(eng.get_by_label("User")).to_be_focused()
        await eng.keyboard.type("eng")
        await eng.keyboard.press("Tab")
        await eng.keyboard.type(_password("eng"))
        await eng.keyboard.press("Enter")
        await expect(eng.locator("#who")).to_contain_text("eng (engineer)")
        await eng.get_by_role("link", name="Schedules").click()
        await eng.get_by_label("Plan", exact=True).select_option(PLAN)
        await eng.get_by_label("Cron").fill("0 9 * * mon-fri")
        await eng.get_by_label("Standing approval", exact=True).select_option(approval_id)
        await eng.get_by_role("button", name="Add schedule").click()
        row = eng.locator("table.schedules tbody tr[data-schedule]")
        await expect(row).to_have_count(1)
        await expect(row).to_contain_text("0 9 * * mon-fri")
        await expect(row).to_contain_text("09:00:00–15:00:00 (UTC)")
        await _shot(eng, "schedules")
        await row.get_by_role("button", name="Remove schedule").click()
        await eng.get_by_role("dialog").get_by_role("button", name="Remove schedule").click()
        await expect(row).to_have_count(0)
