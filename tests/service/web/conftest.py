"""The operator's page in a real headless Chromium (Debian's ``chromium``, driven by
Playwright with that executable). Without the browser these tests are skipped, saying
so — or, with ``STEPAGENT_REQUIRE_BROWSER=1`` (CI, which installs it), they fail."""

from __future__ import annotations

import os
import shutil
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio
from playwright.async_api import Browser, Page, async_playwright

SCREENSHOTS = Path(__file__).resolve().parents[2] / "screenshots"  # kept out of git


def chromium() -> str | None:
    """The Chromium executable, if this machine has one."""
    return os.environ.get("STEPAGENT_CHROMIUM") or shutil.which("chromium")


@pytest_asyncio.fixture
async def browser() -> AsyncIterator[Browser]:
    """A headless Chromium."""
    executable = chromium()
    if executable is None:
        why = "no chromium on this machine (apt-get install chromium)"
        if os.environ.get("STEPAGENT_REQUIRE_BROWSER") == "1":
            pytest.fail(f"STEPAGENT_REQUIRE_BROWSER=1 but {why}")
        pytest.skip(why)
    async with async_playwright() as pw:
        browser = await pw.chromium.launch(
            executable_path=executable, args=["--no-sandbox", "--disable-gpu"]
        )
        errors: list[str] = []
        opened = browser.new_page

        async def new_page(**kwargs: Any) -> Page:
            # every page's uncaught script errors are kept: a test whose page threw fails
            page = await opened(**kwargs)
            page.on("pageerror", lambda error: errors.append(f"{page.url}: {error}"))
            return page

        browser.new_page = new_page  # type: ignore[method-assign]  # the errors watched on every page a test opens
        try:
            yield browser
        finally:
            await browser.close()
        assert not errors, f"the page threw: {errors}"
