"""One name per plan: its id (the file stem) everywhere, the title beside it, and the
API taking the id (the title refused in words naming the id); a plan of another plant
shown as unavailable, the node the DCS lacks named, never a spinner for good."""

from __future__ import annotations

import shutil
from datetime import timedelta
from pathlib import Path

import pytest
from playwright.async_api import Browser, expect

from agent.service.db import default_url
from agent.service.users import Role

from ...run.harness import ROOT, open_loop_plant
from ..harness import PLAN, config_dir, service
from .test_page import _signed_in

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]
TITLE = "TIC-101 open loop"
OTHER = "pure_deadtime_open_loop"  # TIC-601: a node the heater does not have


async def test_a_plan_of_another_plant_is_shown_unavailable(
    tmp_path: Path, browser: Browser
) -> None:
    """Check now of a TIC-601 plan against the heater: the card says unavailable, names
    the node, and offers neither Approve nor Start, after a reload too; the API refuses
    a start of it before an approval is spent."""
    config = config_dir(tmp_path)
    shutil.copy(ROOT / "config" / "plans" / f"{OTHER}.yaml", config / "plans")
    async with service(
        tmp_path, default_url(tmp_path / "db"), open_loop_plant(), config=config
    ) as api:
        op = await api.user("op", Role.OPERATOR)
        page = await _signed_in(browser, api, "op")
        card = page.locator(f'[data-plan="{OTHER}"]')
        await card.get_by_role("button", name="Check now").click()
        gate = card.locator(".gate")
        await expect(gate).to_have_attribute("data-verdict", "UNAVAILABLE", timeout=60_000)
        await expect(gate).to_contain_text("TIC-601.PV")
        await expect(gate).to_contain_text("do not exist on this server")
        await expect(card).not_to_contain_text("Checking the plant")
        await expect(card).not_to_contain_text("source timestamps")
        await expect(card.get_by_role("button", name="Start")).to_be_disabled()
        await expect(card.get_by_role("button", name="Approve")).to_be_disabled()
        await page.reload()
        await expect(gate).to_have_attribute("data-verdict", "UNAVAILABLE")
        await expect(card.get_by_role("button", name="Start")).to_be_disabled()

        body = {"password": api.passwords[op["Authorization"]], "valid_for_h": 8}
        signed = await api.http.post(f"/api/v1/plans/{OTHER}/approvals", json=body, headers=op)
        assert signed.status_code == 201, signed.text
        refused = await api.start(op, OTHER)
        assert refused.status_code == 409, refused.text
        assert "TIC-601.PV" in refused.json()["detail"]
        assert "no approval was spent" in refused.json()["detail"]
        plan = (await api.http.get(f"/api/v1/plans/{OTHER}", headers=op)).json()
        assert [a["runs_used"] for a in plan["approvals"]] == [0]


async def test_a_plan_goes_by_its_id_with_its_title_beside_it(
    tmp_path: Path, browser: Browser
) -> None:
    """The id with the title beside it on the plan's card, in Runs, on the run's page and
    in Schedules; the API takes the id, and refuses the title naming the id."""
    async with service(tmp_path, default_url(tmp_path / "db"), open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        eng = await api.user("eng", Role.ENGINEER)
        by_title = await api.start(op, TITLE)
        assert by_title.status_code == 404
        assert by_title.json()["detail"] == (
            f"no plan {TITLE!r} here: a plan goes by its id, {PLAN!r} for {TITLE!r}"
        )
        assert (await api.approve(op)).status_code == 201
        started = await api.start(op, PLAN)
        assert started.status_code == 202, started.text
        await api.stop(started.json()["id"], op)
        now = api.served.service.clock.now()
        standing = await api.approve(
            op,
            scheduled=True,
            **{"from": now.isoformat()},
            until=(now + timedelta(days=2)).isoformat(),
            max_runs=2,
        )
        schedule = {
            "plan": PLAN,
            "trigger": {"cron": "0 9 * * mon-fri"},
            "windows": [{"start": "09:00", "end": "15:00"}],
            "approval_id": standing.json()["id"],
        }
        assert (
            await api.http.post("/api/v1/schedules", json=schedule, headers=eng)
        ).status_code == 201

        page = await _signed_in(browser, api, "eng")
        card = page.locator(f'[data-plan="{PLAN}"]')
        for where in (card.locator("h3"),):
            await expect(where.locator(".plan-id")).to_have_text(PLAN)
            await expect(where.locator(".plan-title")).to_have_text(TITLE)
        await page.get_by_role("link", name="Runs").click()
        row = page.locator("table.runs tbody tr")
        await expect(row.locator(".plan-id")).to_have_text(PLAN)
        await expect(row.locator(".plan-title")).to_have_text(TITLE)
        await row.get_by_role("link").click()
        heading = page.get_by_role("heading", level=2)
        await expect(heading.locator(".plan-id")).to_have_text(PLAN)
        await expect(heading.locator(".plan-title")).to_have_text(TITLE)
        await page.get_by_role("link", name="Schedules").click()
        scheduled = page.locator("table.schedules tbody tr")
        await expect(scheduled.locator(".plan-id")).to_have_text(PLAN)
        await expect(scheduled.locator(".plan-title")).to_have_text(TITLE)
        # the form offers the plans by id, each titled
        offered = page.get_by_label("Plan", exact=True).locator("option")
        await expect(offered).to_have_count(1)
        assert await offered.get_attribute("value") == PLAN
        await expect(offered).to_have_text(f"{PLAN} — {TITLE}")
