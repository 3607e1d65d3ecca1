"""The page under a service killed (SIGKILL) mid-run and started again on the same port:
it says since when the connection is lost and that the values are stale, greys them,
says what brings the MVs back and that STOP cannot reach the service (STOP still tried on
a click), then reconnects by itself and shows the run as the restarted service has it,
with no reload."""

from __future__ import annotations

import asyncio
import shutil
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.async_api import Browser, expect

from ..harness import ROOT
from .process import ServiceProcess, loopback_port

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

PLAN = "heater_tic101_closed_loop"  # the embedded heater starts with TIC-101 in AUTO


@pytest.fixture
def served(tmp_path: Path) -> Iterator[ServiceProcess]:
    """The service in a process of its own, with the closed-loop plan as shipped."""
    config = tmp_path / "config"
    (config / "plans").mkdir(parents=True)
    shutil.copytree(ROOT / "config" / "plants", config / "plants")
    shutil.copy(ROOT / "config" / "plans" / f"{PLAN}.yaml", config / "plans")
    proc = ServiceProcess(tmp_path, config, loopback_port())
    proc.start()
    try:
        yield proc
    finally:
        proc.stop()


async def test_a_service_killed_and_restarted_under_an_open_page(
    served: ServiceProcess, browser: Browser
) -> None:
    """SIGKILL mid-run: the page says the connection is lost, greys the values, STOP says
    it cannot reach the service and is still sent on a click; restarted on the same port,
    the page reconnects and shows the run's state as the API has it, without a reload."""
    password = served.admin_password()
    page = await browser.new_page(viewport={"width": 1280, "height": 800})
    page.set_default_timeout(30_000)
    await page.goto(served.url + "/")
    await page.get_by_label("User").fill("admin")
    await page.get_by_label("Password", exact=True).fill(password)
    await page.get_by_role("button", name="Sign in").click()
    card = page.locator(f'[data-plan="{PLAN}"]')
    await card.get_by_role("button", name="Approve").click()
    await page.get_by_label("Your password, as your signature").fill(password)
    await page.get_by_role("button", name="Sign and approve").click()
    await expect(card.locator(".approved")).to_be_visible()
    await card.get_by_role("button", name="Start").click()
    await page.wait_for_function(
        "() => Number(document.querySelector('#run-progress')?.dataset.moves) >= 1",
        timeout=90_000,
    )
    run_id = page.url.rsplit("/", 1)[-1]
    await expect(page.locator("#connection")).to_be_hidden()

    served.kill()
    lost = page.locator("#connection")
    await expect(lost).to_contain_text("connection lost at")
    await expect(lost).to_contain_text("values stale")
    await expect(lost).to_contain_text("DCS watchdog (or the agent's return) brings the MVs back")
    assert await page.evaluate("document.body.classList.contains('stale')")
    opacity = await page.locator("#run-progress").evaluate(
        "e => getComputedStyle(e.closest('.values')).opacity"
    )
    assert float(opacity) < 1.0  # greyed
    said = page.locator("#stop-said")
    await expect(said).to_contain_text("STOP cannot reach the service")
    stop_sent: list[str] = []
    page.on("request", lambda r: stop_sent.append(r.url) if r.url.endswith("/stop") else None)
    await page.get_by_role("button", name="STOP").click()  # never blocked by the page
    await expect(said).to_contain_text("STOP cannot reach the service (")
    assert stop_sent == [f"{served.url}/api/v1/runs/{run_id}/stop"]

    await asyncio.to_thread(served.start)
    await expect(lost).to_be_hidden(timeout=60_000)
    assert not await page.evaluate("document.body.classList.contains('stale')")
    token = await page.evaluate("JSON.parse(sessionStorage.getItem('stepagent')).token")
    async with httpx.AsyncClient(base_url=served.url, timeout=30.0) as http:
        run = (
            await http.get(f"/api/v1/runs/{run_id}", headers={"Authorization": f"Bearer {token}"})
        ).json()
    assert not run["live"]  # the killed process's run: taken up by the restart's recovery
    await expect(page.locator("#run-state")).to_have_text(run["state"], timeout=30_000)
    await expect(page.locator("#head-state")).to_have_text(run["state"])
    assert page.url.endswith(run_id)  # the same page: no reload, no navigation
