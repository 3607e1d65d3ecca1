"""The operator's page, each view captured for the docs (``docs/console-*.png`` and
``docs/operator-page.png``), from a real headless Chromium against the service in
lockstep with its embedded simulated heater: plans (checked), a finished run, models,
schedules (one fired) and the audit log, and a run on a 390 px phone.

Prints each file with its size, and three figures of the page (wall clock, s): from
sign-in to the Plans view shown, from a reload (signed in) to the Plans view shown, and
from Start to the run's first progress line.

    python -m bench.console_screenshots [OUT_DIR]

Needs ``chromium`` (``STEPAGENT_CHROMIUM`` for another path) and Playwright.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import sys
import tempfile
import time
from datetime import timedelta
from pathlib import Path
from typing import Any

import httpx
import yaml
from playwright.async_api import Page, async_playwright
from pydantic import SecretStr

from agent.service.db import default_url
from agent.service.server import Served, serving
from agent.service.users import Role, add_user
from agent.settings import Settings
from agent.sim import Mode, Plant, load_plant_file

ROOT = Path(__file__).resolve().parents[1]
PLAN = "heater_tic101_open_loop"
WIDE = {"width": 1280, "height": 800}
RUN_MS = 180_000  # a lockstep test's longest wait in the page


def _config(tmp: Path) -> Path:
    """The open-loop plan, at most an hour of plant time (as the tests have it)."""
    out = tmp / "config"
    shutil.copytree(ROOT / "config" / "plants", out / "plants")
    (out / "plans").mkdir()
    data = yaml.safe_load((ROOT / "config" / "plans" / f"{PLAN}.yaml").read_text())
    data["max_duration_s"] = 3600.0
    (out / "plans" / f"{PLAN}.yaml").write_text(yaml.safe_dump(data))
    return out


def _plant() -> Plant:
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    plant.set_mode_as_operator("TIC-101", Mode.MAN)
    plant.advance(3600.0)
    return plant


def _password(name: str) -> str:
    return f"{name} has a long password"


async def _signed_in(new_page: Any, url: str, name: str, viewport: dict[str, int]) -> Page:
    page: Page = await new_page(viewport=viewport)
    page.set_default_timeout(60_000)
    await page.goto(url + "/")
    await page.get_by_label("User").fill(name)
    await page.get_by_label("Password", exact=True).fill(_password(name))
    await page.get_by_role("button", name="Sign in").click()
    await page.locator("#who").wait_for()
    return page


async def _scheduled_run(served: Served, http: httpx.AsyncClient, op: dict[str, str]) -> None:
    """A standing approval, a schedule under it (as the engineer), fired once."""
    service = served.service
    now = service.clock.now()
    body = {
        "password": _password("op"),
        "scheduled": True,
        "from": (now - timedelta(hours=1)).isoformat(),
        "until": (now + timedelta(days=2)).isoformat(),
        "max_runs": 3,
    }
    approval = (await http.post(f"/api/v1/plans/{PLAN}/approvals", json=body, headers=op)).json()
    eng = await _token(http, "eng")
    schedule = {
        "plan": PLAN,
        "trigger": {"cron": "0 9 * * mon-fri"},
        "windows": [{"start": "00:00", "end": "23:59"}],
        "timezone": "Europe/Amsterdam",
        "approval_id": approval["id"],
    }
    made = (await http.post("/api/v1/schedules", json=schedule, headers=eng)).json()
    run_id = await service.schedules.fire(made["id"])
    live = service.live.get(run_id) if run_id is not None else None
    if live is not None:  # STOP it: its last result then says ABORTED, its return done
        await http.post(f"/api/v1/runs/{live.id}/stop", headers=op)
        await asyncio.wait_for(live.ended.wait(), 120)


async def _token(http: httpx.AsyncClient, name: str) -> dict[str, str]:
    form = {"username": name, "password": _password(name)}
    r = await http.post("/api/v1/token", data=form)
    return {"Authorization": f"Bearer {r.json()['access_token']}"}


async def _shots(served: Served, out: Path) -> dict[str, float]:
    """Each view's screenshot into ``out``; the page's two timings."""
    url = served.url
    executable = os.environ.get("STEPAGENT_CHROMIUM") or shutil.which("chromium")
    async with (
        async_playwright() as pw,
        httpx.AsyncClient(base_url=url, timeout=60.0) as http,
    ):
        browser = await pw.chromium.launch(
            executable_path=executable, args=["--no-sandbox", "--disable-gpu"]
        )
        t0 = time.perf_counter()
        page = await _signed_in(browser.new_page, url, "op", WIDE)
        card = page.locator(f'[data-plan="{PLAN}"]')
        await card.wait_for()
        signin_s = time.perf_counter() - t0  # sign-in (one argon2 check) and the Plans view
        t0 = time.perf_counter()
        await page.reload()  # signed in already: the page's load and its Plans view alone
        await card.wait_for()
        load_s = time.perf_counter() - t0
        await card.get_by_role("button", name="Check now").click()
        await card.locator(".gate time").wait_for()
        await page.screenshot(path=str(out / "console-plans.png"))
        await card.get_by_role("button", name="Approve").click()
        await page.get_by_label("Your password, as your signature").fill(_password("op"))
        await page.get_by_role("button", name="Sign and approve").click()
        await card.locator(".approved").wait_for()
        t1 = time.perf_counter()
        await card.get_by_role("button", name="Start").click()
        await page.locator("#run-progress").wait_for(timeout=RUN_MS)
        first_s = time.perf_counter() - t1
        phone = await _signed_in(browser.new_page, url, "op", {"width": 390, "height": 800})
        await phone.goto(page.url)
        await phone.locator("#run-progress").wait_for(timeout=RUN_MS)
        await phone.screenshot(path=str(out / "console-run-phone.png"))
        await page.locator("#run-state", has_text="DONE").wait_for(timeout=RUN_MS)
        await page.locator("table.models").wait_for()
        await page.screenshot(path=str(out / "operator-page.png"))  # its top: a few 100 kB less
        await page.get_by_role("link", name="Models").click()
        await page.locator("table.catalog").wait_for()
        await page.screenshot(path=str(out / "console-models.png"))

        await _scheduled_run(served, http, await _token(http, "op"))
        eng = await _signed_in(browser.new_page, url, "eng", WIDE)
        await eng.get_by_role("link", name="Schedules").click()
        await eng.locator("table.schedules tbody tr[data-schedule]").first.wait_for()
        await eng.screenshot(path=str(out / "console-schedules.png"))
        await eng.get_by_role("link", name="Audit").click()
        await eng.locator("table.audit tbody tr").first.wait_for()
        await eng.screenshot(path=str(out / "console-audit.png"))
        await browser.close()
    return {
        "sign-in to Plans shown (s)": signin_s,
        "page reload to Plans shown (s)": load_s,
        "Start to first progress (s)": first_s,
    }


async def capture(out: Path) -> dict[str, float]:
    """Serve, capture into ``out``; the page's timings."""
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        settings = Settings(
            data_dir=tmp / "data",
            config_dir=_config(tmp),
            database_url=SecretStr(default_url(tmp / "db")),
            instance="unit-a",
            service_port=0,
            dcs_endpoint=None,
            site_timezone="Europe/Amsterdam",
        )
        async with serving(settings, port=0, lockstep=True, plant=_plant()) as served:
            for name, role in (("op", Role.OPERATOR), ("eng", Role.ENGINEER)):

                def add(session: Any, name: str = name, role: Role = role) -> None:
                    add_user(session, name, role, _password(name))

                await served.service.db.run(add)
            return await _shots(served, out)


def main(out: Path) -> None:
    """Capture, then print each file with its size and the timings."""
    out.mkdir(parents=True, exist_ok=True)
    timings = asyncio.run(capture(out))
    print(f"{'file':<28} {'kB':>6}")
    for f in sorted(out.glob("*.png")):
        if f.name.startswith("console-") or f.name == "operator-page.png":
            print(f"{f.name:<28} {f.stat().st_size / 1000:>6.0f}")
    for what, s in timings.items():
        print(f"{what:<34} {s:6.2f}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs")
