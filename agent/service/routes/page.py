"""The operator's page (plain HTML, CSS and JS at ``/`` and ``/web``) and the API docs
(``/api/v1/docs``), whose Swagger UI is served from its package, not a CDN.

The security headers of every response (the page's too) are set around the whole app:
:mod:`agent.service.surface`.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles
from swagger_ui_bundle import swagger_ui_path

__all__ = ["DOCS_ASSETS", "WEB", "add_page"]

WEB = Path(__file__).parent.with_name("web")  # agent/service/web
DOCS_ASSETS = Path(str(swagger_ui_path))


def add_page(app: FastAPI) -> None:
    """Serve the page and the API docs from ``app`` (after the API's routes).

    Parameters
    ----------
    app
        The service's app.
    """

    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(WEB / "index.html")

    @app.get("/api/v1/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        return HTMLResponse((WEB / "docs.html").read_text(encoding="utf-8"))

    app.mount("/api/v1/docs/assets", StaticFiles(directory=DOCS_ASSETS), name="docs")
    app.mount("/web", StaticFiles(directory=WEB), name="web")
