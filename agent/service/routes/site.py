"""``GET /api/v1/site``: what the page needs to know of the site, read-only: its time zone
(``STEPAGENT_SITE_TIMEZONE``, default UTC: every absolute time is shown in it, with its
zone) and this instance's name.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from agent.service.routes.deps import Reader
from agent.service.service import Service

__all__ = ["add_site_routes"]


def add_site_routes(api: APIRouter, service: Service, timezone: str) -> None:
    """Add the site route to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    service
        The running service (its instance's name).
    timezone
        The site's IANA time zone (validated by :class:`agent.settings.Settings`).
    """

    @api.get("/site")
    async def site(_user: Reader) -> dict[str, Any]:
        return {"timezone": timezone, "instance": service.instance}
