"""The operator's console when something goes wrong: each error where the action was
(inside the approval dialog, kept open; beside Start), in the plan's tag names; the run's
state in a header that stays on screen; a NO-GO plan's Start disabled and refused by the
API before an approval is spent; the gate at a run's start on the plan's card."""

from __future__ import annotations

from pathlib import Path

import pytest
from playwright.async_api import Browser, expect

from agent.service.db import default_url
from agent.service.users import Role
from agent.sim import Mode

from ...run.harness import open_loop_plant
from ..harness import PLAN, service
from .test_page import RUN_S, _password, _signed_in

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


async def test_errors_show_where_the_action_was(tmp_path: Path, browser: Browser) -> None:
    """A Start without approval: the refusal beside Start. A wrong signature: the refusal
    inside the dialog, still open. A second Start while a run holds the OP: the lease
    named by the plan's tag, not the server's node id. The run's state stays on screen
    scrolled to the bottom; the plan's card then shows the gate run at the start."""
    plant = open_loop_plant()
    async with service(tmp_path, default_url(tmp_path / "db"), plant) as api:
        await api.user("op", Role.OPERATOR)
        page = await _signed_in(browser, api, "op")
        card = page.locator(f'[data-plan="{PLAN}"]')
        said = card.locator(".action-error")
        await card.get_by_role("button", name="Start").click()
        await expect(said).to_contain_text("approval")
        await expect(page.locator("#error")).to_be_hidden()

        await card.get_by_role("button", name="Approve").click()
        await page.get_by_label("Your password, as your signature").fill("not my password")
        await page.get_by_role("button", name="Sign and approve").click()
        await expect(page.locator("#approve-error")).to_have_text(
            "the password is not op's: the approval was not signed"
        )
        assert await page.locator("#approve").get_attribute("open") is not None  # kept open
        await page.get_by_label("Your password, as your signature").fill(_password("op"))
        await page.get_by_role("button", name="Sign and approve").click()
        await expect(card.locator(".approved")).to_contain_text("(manual) signed by op")
        assert await page.locator("#approve").get_attribute("open") is None

        await card.get_by_role("button", name="Start").click()
        await expect(page.locator("#run-progress")).to_contain_text("move", timeout=RUN_S)
        await page.evaluate("window.scrollTo(0, document.body.scrollHeight)")
        head = page.locator("#head-state")
        await expect(head).to_be_in_viewport()
        await expect(head).to_have_text(await page.locator("#run-state").inner_text())

        await page.get_by_role("link", name="Plans").click()
        await card.get_by_role("button", name="Start").click()
        await expect(said).to_contain_text("TIC-101.OP is held by run")
        assert "nsu=" not in await said.inner_text()
        # the gate the run ran at its start is the card's now
        await expect(card.locator(".gate")).to_contain_text("Gate at the start of the last run")


async def test_a_no_go_plan_cannot_be_started(tmp_path: Path, browser: Browser) -> None:
    """TIC-101 in AUTO for the open-loop plan: Check now says NO-GO, Start is disabled, the
    approval dialog warns; the API refuses the start (409, in words) and the approval is
    not spent."""
    plant = open_loop_plant()
    plant.set_mode_as_operator("TIC-101", Mode.AUTO)
    async with service(tmp_path, default_url(tmp_path / "db"), plant) as api:
        op = await api.user("op", Role.OPERATOR)
        page = await _signed_in(browser, api, "op")
        card = page.locator(f'[data-plan="{PLAN}"]')
        start = card.get_by_role("button", name="Start")
        await expect(start).to_be_enabled()
        await card.get_by_role("button", name="Check now").click()
        await expect(card.locator(".gate")).to_have_attribute(
            "data-verdict", "NO-GO", timeout=60_000
        )
        await expect(start).to_be_disabled()
        await card.get_by_role("button", name="Approve").click()
        await expect(page.locator("#approve-warn")).to_contain_text("said NO-GO")
        await page.get_by_role("button", name="Cancel").click()
        await page.reload()
        await expect(start).to_be_disabled()  # the plan's last gate, not the page's

        assert (await api.approve(op)).status_code == 201
        refused = await api.start(op)
        assert refused.status_code == 409, refused.text
        assert "its last pre-test check" in refused.json()["detail"]
        assert "NO-GO" in refused.json()["detail"]
        assert "no approval was spent" in refused.json()["detail"]
        plan = (await api.http.get(f"/api/v1/plans/{PLAN}", headers=op)).json()
        assert [a["runs_used"] for a in plan["approvals"]] == [0]
        runs = (await api.http.get("/api/v1/runs", headers=op)).json()
        assert runs == []  # nothing started, nothing aborted
