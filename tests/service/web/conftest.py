"""The operator's page in a real headless Chromium (Debian's ``chromium``, driven by
Playwright with that executable). Without the browser these tests are skipped, saying
so — or, with ``STEPAGENT_REQUIRE_BROWSER=1`` (CI, which installs it), they fail."""

from __future__ import annotations

import os
import shutil
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
import pytest_asyncio
from playwright.async_api import Browser, async_playwright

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
        try:
            yield browser
        finally:
            await browser.close()
