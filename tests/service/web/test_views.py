"""The console's views for issue 26: times with their zone and clock, units in the
envelope (inside the approval dialog too), the tab's title, nav hidden before sign-in;
the audit view (engineers and admins) filtered by run, a refused signature's row saying
why; a schedule added from a plan picker and its standing approvals, its next fire in
its own zone, its last run linked, and its removal asked first."""

from __future__ import annotations

import re
from datetime import timedelta
from pathlib import Path

import pytest
from playwright.async_api import Browser, expect

from agent.service.db import default_url
from agent.service.users import Role

from ...run.harness import open_loop_plant
from ..harness import PLAN, service
from .test_page import _password, _shot, _signed_in

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

ZONE = "Europe/Amsterdam"
#: "2026-01-05 08:00:00 Europe/Amsterdam, plant time": a time, its zone and its clock
PLANT_TIME = re.compile(rf"\d{{4}}-\d\d-\d\d \d\d:\d\d:\d\d {ZONE}, plant time")


async def test_times_have_their_zone_and_the_envelope_its_units(
    tmp_path: Path, browser: Browser
) -> None:
    """Before sign-in no nav and no Sign out. Signed in: the tab says the view; a check's
    time in the site's zone, said to be plant time; the envelope's limits, max move and
    amplitude with the units the DCS publishes, in the approval dialog too, which at
    390 px clips nothing of what is signed; the approval's end in the site's zone, and a
    standing approval's dates typed in it. Another tab's Plans, back in focus, reads the
    gate and the units again."""
    db = default_url(tmp_path / "db")
    async with service(tmp_path, db, open_loop_plant(), site_timezone=ZONE) as api:
        op = await api.user("op", Role.OPERATOR)
        before = await browser.new_page(viewport={"width": 1280, "height": 800})
        await before.goto(api.served.url + "/")
        await expect(before.get_by_label("User")).to_be_visible()
        await expect(before.locator("#nav")).to_be_hidden()
        await expect(before.get_by_role("button", name="Sign out")).to_be_hidden()

        other = await _signed_in(browser, api, "op")  # another tab, on Plans before the check
        await expect(other.locator(f'[data-plan="{PLAN}"]')).to_contain_text("Not checked yet.")
        page = await _signed_in(browser, api, "op")
        await expect(page).to_have_title("Plans — stepagent")
        card = page.locator(f'[data-plan="{PLAN}"]')
        await expect(card.locator(".stop-when, caption")).to_contain_text(
            "units are shown once a check has read them"
        )
        await card.get_by_role("button", name="Check now").click()
        await expect(card.locator(".gate time")).to_have_text(PLANT_TIME, timeout=60_000)
        envelope = card.locator("table.envelope")
        await expect(envelope).to_contain_text("40 .. 60 %")  # the OP's limits
        await expect(envelope).to_contain_text("320 .. 380 °C")  # the outlet's
        await expect(envelope.locator("tbody tr").first).to_contain_text(re.compile(r"±[\d.]+ %"))
        # the other tab's card, back in focus, reads the plans again: the gate, the units
        await other.evaluate("window.dispatchEvent(new Event('focus'))")
        again = other.locator(f'[data-plan="{PLAN}"]')
        await expect(again.locator(".gate time")).to_have_text(PLANT_TIME)
        await expect(again.locator("table.envelope")).to_contain_text("40 .. 60 %")

        # a standing approval's dates are typed in the site's zone, whatever the browser's
        await card.get_by_role("button", name="Approve").click()
        await page.get_by_label("scheduled runs from").check()
        await page.get_by_label("from", exact=True).fill("2026-01-06T09:00")
        await page.get_by_label("until", exact=True).fill("2026-01-08T09:00")
        await expect(page.locator("#approve-until")).to_contain_text(f"({ZONE}, plant time)")
        await page.get_by_label("Your password, as your signature").fill(_password("op"))
        await page.get_by_role("button", name="Sign and approve").click()
        await expect(card.locator(".approved")).to_contain_text("(standing) signed by op")
        plan = (await api.http.get(f"/api/v1/plans/{PLAN}", headers=op)).json()
        (standing,) = plan["approvals"]
        assert (standing["from"], standing["until"]) == (  # CET: UTC+1 in January
            "2026-01-06T08:00:00+00:00",
            "2026-01-08T08:00:00+00:00",
        )

        phone = await _signed_in(browser, api, "op", width=390)
        await phone.locator(f'[data-plan="{PLAN}"]').get_by_role("button", name="Approve").click()
        signed = phone.locator("#approve-what")
        await expect(signed).to_contain_text("40 .. 60 %")
        clipped = await phone.evaluate(
            """() => {
                const dlg = document.querySelector("#approve");
                const edge = dlg.getBoundingClientRect().right;
                const cells = [...dlg.querySelectorAll("#approve-what td, #approve-what code")];
                return { wide: dlg.scrollWidth > dlg.clientWidth,
                         out: cells.filter((c) => c.getBoundingClientRect().right > edge + 0.5)
                                   .map((c) => c.textContent) };
            }"""
        )
        assert clipped == {"wide": False, "out": []}, clipped
        await _shot(phone, "approve-phone")
        await phone.get_by_label("Your password, as your signature").fill(_password("op"))
        await phone.get_by_role("button", name="Sign and approve").click()
        approved = phone.locator(".approved")
        await expect(approved).to_contain_text(re.compile(rf"valid until .*{ZONE}, plant time"))


async def test_the_audit_view_and_a_schedule_from_pickers(tmp_path: Path, browser: Browser) -> None:
    """A wrong signature and a standing approval; the engineer picks the plan and that
    approval in the form (nothing typed but the trigger), sees the next fire in the
    schedule's zone, then its last run linked once it fired; removing it asks first
    (kept on "Keep it"). The audit view — not in an operator's nav — shows the refused
    signature with its reason, and filtered by the run only that run's rows: the
    scheduler's start of it and the STOP."""
    async with service(tmp_path, default_url(tmp_path / "db"), open_loop_plant()) as api:
        op = await api.user("op", Role.OPERATOR)
        await api.user("eng", Role.ENGINEER)
        wrong = {"password": "not my password", "valid_for_h": 1}
        await api.http.post(f"/api/v1/plans/{PLAN}/approvals", json=wrong, headers=op)
        now = api.served.service.clock.now()
        made = await api.approve(
            op,
            scheduled=True,
            **{"from": (now - timedelta(hours=1)).isoformat()},
            until=(now + timedelta(days=2)).isoformat(),
            max_runs=3,
        )
        approval = made.json()["id"]

        operator = await _signed_in(browser, api, "op")
        await expect(operator.get_by_role("link", name="Schedules")).to_be_visible()
        await expect(operator.get_by_role("link", name="Audit")).to_be_hidden()

        eng = await _signed_in(browser, api, "eng")
        await eng.get_by_role("link", name="Schedules").click()
        await expect(eng).to_have_title("Schedules — stepagent")
        await eng.get_by_label("Plan", exact=True).select_option(PLAN)
        picked = eng.get_by_label("Standing approval", exact=True)
        await expect(picked.locator("option")).to_have_count(1)
        await expect(picked).to_have_value(str(approval))
        await expect(picked).to_contain_text("3 of 3 runs left")
        await eng.get_by_label("Cron").fill("0 9 * * *")
        await eng.get_by_label("window start").fill("00:00")
        await eng.get_by_label("window end").fill("23:59")
        await eng.get_by_label("Time zone").fill(ZONE)
        await eng.get_by_role("button", name="Add schedule").click()
        row = eng.locator("table.schedules tbody tr[data-schedule]")
        await expect(row).to_have_count(1)
        await expect(row.locator("time")).to_have_text(
            re.compile(rf"\d\d:\d\d:\d\d {ZONE}, wall clock")
        )
        await expect(row).to_contain_text("not fired yet")
        schedule_id = int(await row.get_attribute("data-schedule") or 0)
        run_id = await api.served.service.schedules.fire(schedule_id)
        assert run_id is not None
        await eng.reload()
        link = row.get_by_role("link", name=f"run {run_id[:8]}")
        await expect(link).to_have_attribute("href", f"#/run/{run_id}")

        await row.get_by_role("button", name=f"Remove schedule {schedule_id}").click()
        asked = eng.get_by_role("dialog")
        await expect(asked).to_contain_text(f"Remove schedule {schedule_id}")
        await asked.get_by_role("button", name="Keep it").click()
        await expect(row).to_have_count(1)
        await row.get_by_role("button", name=f"Remove schedule {schedule_id}").click()
        await eng.get_by_role("dialog").get_by_role("button", name="Remove schedule").click()
        await expect(row).to_have_count(0)
        await api.stop(run_id, op)
        await api.served.service.audit.flush()

        await eng.get_by_role("link", name="Audit").click()
        await expect(eng).to_have_title("Audit — stepagent")
        table = eng.locator("table.audit")
        refused = table.locator("tr", has_text=f"POST /api/v1/plans/{PLAN}/approvals").filter(
            has_text="401"
        )
        await expect(refused).to_contain_text("the password is not op's")
        await _shot(eng, "audit")
        await eng.get_by_label("Run id").fill(run_id)
        await eng.get_by_role("button", name="Filter").click()
        await expect(eng).to_have_url(re.compile(f"#/audit/{run_id}$"))
        rows = table.locator("tbody tr")
        await expect(rows.first).to_contain_text(run_id)
        for text in await rows.all_inner_texts():
            assert run_id in text, text
        await expect(table).to_contain_text(f"POST /api/v1/runs/{run_id}/stop")
        fired = table.locator("tr", has_text=f"fire of schedule {schedule_id}")
        await expect(fired).to_contain_text(
            f"started run {run_id}"
        )  # who started it: the scheduler
        await expect(fired).to_contain_text("scheduler")
