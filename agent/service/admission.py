"""How many requests the service takes at once, with room kept for STOP.

uvicorn's own ``limit_concurrency`` counts open connections and answers 503 to whatever
comes next, before any route, so 100 idle or half-sent connections refused an
operator's STOP. Here the bound is on requests the app is handling (a request body
being read counts), checked as the outermost layer of the app: beyond
``max_requests`` a request is answered 503 at once with ``Retry-After``. A STOP of a run
(``POST /api/v1/runs/{id}/stop`` without a body) is not counted against it: STOPs have
:data:`STOP_RESERVE` places of their own. A STOP holds its place only for the time of a
token read and a flag set in memory, so whoever fills the reserve has to keep sending
STOPs of their own, each with a bearer token (answered 401 in milliseconds when it is not
good); a request with a body, or without a bearer token, never takes a STOP's place. The
route still checks who sends the STOP: the reserve decides only that it is let in.

Idle and half-sent connections are bounded apart, by :class:`~agent.service.surface.
HeadTimeoutH11` (closed after the request timeout, the longest-idle one closed to make
room for a new one).
"""

from __future__ import annotations

import re

from starlette.datastructures import Headers
from starlette.types import ASGIApp, Receive, Scope, Send

from agent.service.surface import answer_with_headers

__all__ = ["STOP_RESERVE", "Admission", "is_stop"]

STOP_RESERVE = 16  # STOP requests taken at once beyond the limit of the others
_STOP_PATH = re.compile(r"/api/v1/runs/[^/]+/stop")


def is_stop(scope: Scope) -> bool:
    """The request is a STOP of a run that could be an operator's: it sends no body (a STOP
    has none) and carries a bearer token (one without cannot stop anything, so it takes
    no STOP's place: a flood of them waits with the other requests)."""
    if scope.get("method") != "POST" or not _STOP_PATH.fullmatch(scope.get("path", "")):
        return False
    headers = Headers(scope=scope)
    if not headers.get("authorization", "").lower().startswith("bearer "):
        return False
    return "transfer-encoding" not in headers and headers.get("content-length", "0") == "0"


class Admission:
    """The ASGI middleware bounding requests in progress (outermost, around
    :class:`~agent.service.surface.Surface`).

    Parameters
    ----------
    app
        The app, with its surface.
    max_requests
        Requests other than STOP handled at once; more are answered 503.
    stop_reserve
        STOP requests handled at once, apart from the others.
    """

    def __init__(self, app: ASGIApp, *, max_requests: int, stop_reserve: int = STOP_RESERVE):
        self.app = app
        self.limits = {"stop": stop_reserve, "other": max_requests}
        self.in_progress = {"stop": 0, "other": 0}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        kind = "stop" if is_stop(scope) else "other"
        if self.in_progress[kind] >= self.limits[kind]:
            what = "STOP requests" if kind == "stop" else "requests"
            await answer_with_headers(
                scope,
                send,
                503,
                f"the service is handling {self.limits[kind]} {what} already: try again",
                retry_after_s=1,
            )
            return
        self.in_progress[kind] += 1
        try:
            await self.app(scope, receive, send)
        finally:
            self.in_progress[kind] -= 1
