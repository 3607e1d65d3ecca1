"""The API docs in a real headless Chromium: Swagger UI from the package renders every
route under the service's own Content-Security-Policy, and asks no other origin for
anything."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlsplit

import pytest
from playwright.async_api import Browser, ConsoleMessage, Request, expect

from agent.service.db import default_url

from ...run.harness import open_loop_plant
from ..harness import service

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


async def test_the_api_docs_render_offline_under_the_csp(tmp_path: Path, browser: Browser) -> None:
    """/api/v1/docs lists the routes (sign-in, runs, health) from /api/v1/openapi.json,
    every request the page makes goes to this service, and nothing breaks the CSP."""
    async with service(tmp_path, default_url(tmp_path / "db"), open_loop_plant()) as api:
        page = await browser.new_page()
        page.set_default_timeout(30_000)
        origins: set[str] = set()
        refused: list[str] = []

        def asked(request: Request) -> None:
            parts = urlsplit(request.url)
            origins.add(f"{parts.scheme}://{parts.netloc}")

        def said(message: ConsoleMessage) -> None:
            if "Content Security Policy" in message.text or message.type == "error":
                refused.append(message.text)

        page.on("request", asked)
        page.on("console", said)
        answer = await page.goto(api.served.url + "/api/v1/docs")
        assert answer is not None
        assert "frame-ancestors 'none'" in answer.headers["content-security-policy"]
        await expect(page.locator(".opblock-summary-path").first).to_be_visible()
        paths = await page.locator(".opblock-summary-path").all_inner_texts()
        for route in ("/api/v1/token", "/api/v1/runs", "/api/v1/health"):
            assert any(p.replace("\u200b", "") == route for p in paths), (route, paths)
        await expect(page.get_by_role("button", name="Authorize")).to_be_visible()
        assert origins == {api.served.url}
        assert refused == []
