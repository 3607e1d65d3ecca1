"""What the service shows the network, before any route runs: the Host names it answers
to, the largest body it reads, how long a client may take to send a request, and the
security headers on every response.

:class:`Surface` wraps the whole ASGI app (API, page, static files, docs and the error
answers alike), so nothing the routes do can skip it. A request for a Host name not in
the allow-list is answered 400 (DNS rebinding: a page of another site whose name was made
to point here); a body is read in full *before* the route (and so before authentication
and parsing) but never beyond ``max_body_bytes``: a larger ``Content-Length`` is
refused unread and a chunked body is cut off where it passes the limit (413); a body
that does not arrive within ``timeout_s`` is answered 408. :class:`HeadTimeoutH11` is
uvicorn's h11 protocol with the same bound on a request's head (uvicorn has none: a
half-sent request would hold its connection forever).
"""

from __future__ import annotations

import asyncio
import json
import ssl
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from uvicorn.protocols.http.h11_impl import H11Protocol

from agent.errors import SettingsError
from agent.settings import Settings
from agent.sim.security import is_loopback

__all__ = [
    "SECURITY_HEADERS",
    "HeadTimeoutH11",
    "Listening",
    "Surface",
    "answer_with_headers",
    "head_timeout_protocol",
    "host_name",
    "listening",
]

# The operator's page and the API docs are served from this process alone: no script,
# style or image from elsewhere, no inline script, no framing, no referrer sent on. The
# page shows the report image as a blob: URL; the docs' stylesheet draws icons as data:.
SECURITY_HEADERS: dict[str, str] = {
    "Content-Security-Policy": (
        "default-src 'self'; img-src 'self' data: blob:; object-src 'none'; "
        "base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
    ),
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
}
HSTS = ("Strict-Transport-Security", "max-age=31536000")  # over TLS only


def host_name(value: str) -> str:
    """The name in a ``Host`` header, without its port, lower case (``[::1]:8080`` ->
    ``::1``)."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1:].split("]", 1)[0]
    name = value.rsplit(":", 1)[0] if value.count(":") == 1 else value
    return name.rstrip(".")


class Surface:
    """The ASGI middleware around the whole app.

    Parameters
    ----------
    app
        The app (FastAPI).
    hosts
        Host names the service answers to (compared without port, case-insensitively).
    max_body_bytes
        Largest request body read, bytes.
    timeout_s
        Longest a request body may take to arrive, s.
    """

    def __init__(
        self, app: ASGIApp, *, hosts: Iterable[str], max_body_bytes: int, timeout_s: float
    ) -> None:
        self.app = app
        self.hosts = frozenset(host_name(h) for h in hosts)
        self.max_body_bytes = max_body_bytes
        self.timeout_s = timeout_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        secured = _with_headers(send, tls=scope.get("scheme") == "https")
        headers = Headers(scope=scope)
        host = headers.get("host")
        if host is None or host_name(host) not in self.hosts:
            shown = "none" if host is None else repr(host[:100])
            await _answer(
                secured,
                400,
                f"Host {shown} is not a name this service answers to "
                "(STEPAGENT_SERVICE_HOSTS lists more)",
            )
            return
        declared = headers.get("content-length")
        chunked = "chunked" in headers.get("transfer-encoding", "").lower()
        if declared is None and not chunked:
            await self.app(scope, receive, secured)
            return
        if declared is not None and (not declared.isdigit() or int(declared) > self.max_body_bytes):
            await _answer(secured, 413, self._too_large(declared))
            return
        body = bytearray()
        try:
            async with asyncio.timeout(self.timeout_s):
                more = True
                while more:
                    message = await receive()
                    if message["type"] == "http.disconnect":
                        return  # the client has gone: nobody to answer
                    body += message.get("body", b"")
                    if len(body) > self.max_body_bytes:
                        await _answer(secured, 413, self._too_large(None))
                        return
                    more = message.get("more_body", False)
        except TimeoutError:
            await _answer(
                secured, 408, f"the request body did not arrive within {self.timeout_s:g} s"
            )
            return
        await self.app(scope, _replay(bytes(body), receive), secured)

    def _too_large(self, declared: str | None) -> str:
        size = f"a body of {declared[:20]} bytes" if declared is not None else "a longer body"
        return f"{size}: this service reads at most {self.max_body_bytes} bytes"


def _replay(body: bytes, receive: Receive) -> Receive:
    """A ``receive`` that gives the body read already, then the client's own messages
    (its disconnect)."""
    given = False

    async def replayed() -> Message:
        nonlocal given
        if not given:
            given = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replayed


def _with_headers(send: Send, *, tls: bool) -> Send:
    """``send`` with the security headers on every response (those a route set kept)."""
    extra = [*SECURITY_HEADERS.items(), *([HSTS] if tls else [])]

    async def sending(message: Message) -> None:
        if message["type"] == "http.response.start":
            raw: list[tuple[bytes, bytes]] = list(message.get("headers", []))
            present = {k.lower() for k, _ in raw}
            raw += [
                (k.lower().encode(), v.encode())
                for k, v in extra
                if k.lower().encode() not in present
            ]
            message = {**message, "headers": raw}
        await send(message)

    return sending


async def _answer(send: Send, status: int, detail: str, retry_after_s: int | None = None) -> None:
    body = json.dumps({"detail": detail}).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        (b"connection", b"close"),
    ]
    if retry_after_s is not None:
        headers.append((b"retry-after", str(retry_after_s).encode()))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


async def answer_with_headers(
    scope: Scope, send: Send, status: int, detail: str, *, retry_after_s: int | None = None
) -> None:
    """A one-sentence answer (``{"detail": ...}``) with the security headers, from a
    layer outside :class:`Surface`; the connection is closed after it."""
    secured = _with_headers(send, tls=scope.get("scheme") == "https")
    await _answer(secured, status, detail, retry_after_s)


class HeadTimeoutH11(H11Protocol):
    """uvicorn's h11 protocol, closing a connection whose next request's head has not
    arrived within ``HeadTimeoutH11.timeout_s`` of its opening or of the last response;
    and, with more than ``HeadTimeoutH11.max_connections`` open, closing the one idle
    longest (no request in progress: kept alive, or its head half-sent) to make room for
    the newest. A flood of idle connections then cannot keep an operator's out (as
    uvicorn's ``limit_concurrency`` did, refusing whatever came next with 503).

    Set the class attributes (a subclass per server, see :func:`head_timeout_protocol`):
    uvicorn builds the protocol itself from its class.
    """

    timeout_s = 10.0
    max_connections: int | None = None

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._head_timer: asyncio.TimerHandle | None = None
        self._head_cycle: object = None
        self._idle_since = 0.0

    @property
    def idle(self) -> bool:
        """No request in progress on it (none yet, or the last one answered)."""
        return self.cycle is None or self.cycle.response_complete

    def _make_room(self) -> None:
        others = [
            c
            for c in self.connections
            if isinstance(c, HeadTimeoutH11)
            and c is not self
            and c.idle
            and not c.transport.is_closing()
        ]
        if not others:  # every other one has a request in progress: this one goes
            self.transport.close()
            return
        oldest = min(others, key=lambda c: c._idle_since)
        oldest.transport.close()

    def _arm(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
        self._head_cycle = self.cycle
        self._head_timer = self.loop.call_later(self.timeout_s, self._head_late)

    def _head_late(self) -> None:
        self._head_timer = None
        waiting = self.cycle is None or self.cycle.response_complete
        if self.cycle is self._head_cycle and waiting and not self.transport.is_closing():
            self.transport.close()  # no answer: h11 has no request to answer yet

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        super().connection_made(transport)  # type: ignore[arg-type]  # uvicorn's narrower type
        self._idle_since = self.loop.time()
        self._arm()
        if self.max_connections is not None and len(self.connections) > self.max_connections:
            self._make_room()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._idle_since = self.loop.time()
        if not self.transport.is_closing():
            self._arm()

    def connection_lost(self, exc: Exception | None) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None
        super().connection_lost(exc)


def head_timeout_protocol(
    timeout_s: float, max_connections: int | None = None
) -> type[HeadTimeoutH11]:
    """An h11 protocol class whose request heads must arrive within ``timeout_s``, s,
    and of which at most ``max_connections`` stay open (the idlest closed for a new one)."""
    attributes = {"timeout_s": timeout_s, "max_connections": max_connections}
    return type("HeadTimeoutH11", (HeadTimeoutH11,), attributes)


@dataclass(frozen=True)
class Listening:
    """Where and how the API listens, decided before anything is opened or written.

    Attributes
    ----------
    host
        The address bound.
    hosts
        The Host names it answers to: ``host``, ``localhost`` and ``STEPAGENT_SERVICE_HOSTS``.
    tls_cert, tls_key
        The certificate and key of HTTPS (``None``: plain HTTP).
    notice
        What the service says of it at start (TLS, or plain HTTP and on what network).
    """

    host: str
    hosts: tuple[str, ...]
    tls_cert: Path | None
    tls_key: Path | None
    notice: str

    @property
    def scheme(self) -> str:
        """``https`` with TLS, else ``http``."""
        return "https" if self.tls_cert is not None else "http"


def listening(settings: Settings, host: str, *, insecure_http: bool = False) -> Listening:
    """Check where the API may listen: beyond loopback only over TLS (or when the
    operator said ``--insecure-http``), with a certificate and key that load.

    Parameters
    ----------
    settings
        The process's settings (``TLS_CERT``, ``TLS_KEY``, ``SERVICE_HOSTS``).
    host
        The address to bind (``--host``).
    insecure_http
        Serve plain HTTP beyond loopback all the same.

    Raises
    ------
    SettingsError
        A non-loopback host without TLS, one of the certificate and key without the
        other, or a pair that does not load.
    """
    cert, key = settings.tls_cert, settings.tls_key
    if (cert is None) != (key is None):
        given, missing = ("TLS_CERT", "TLS_KEY") if key is None else ("TLS_KEY", "TLS_CERT")
        raise SettingsError(
            "environment",
            f"STEPAGENT_{missing}",
            None,
            f"STEPAGENT_{given} is set: HTTPS needs the certificate and its key both",
        )
    if cert is not None and key is not None:
        try:
            ssl.create_default_context(ssl.Purpose.CLIENT_AUTH).load_cert_chain(cert, key)
        except (OSError, ssl.SSLError) as exc:
            why = getattr(exc, "strerror", None) or str(exc)
            raise SettingsError(
                "environment",
                "STEPAGENT_TLS_CERT",
                str(cert),
                f"the certificate and key (STEPAGENT_TLS_KEY={key}) do not load: {why}",
            ) from None
        notice = f"HTTPS (certificate {cert})"
    elif is_loopback(host):
        notice = "plain HTTP on loopback only"
    elif insecure_http:
        notice = (
            f"PLAIN HTTP on {host} (--insecure-http): passwords and tokens cross the "
            "network readable by anyone on it"
        )
    else:
        raise SettingsError(
            "option",
            "--host",
            host,
            "beyond loopback the API is served over TLS only: set STEPAGENT_TLS_CERT and "
            "STEPAGENT_TLS_KEY, or give --insecure-http to serve plain HTTP anyway",
        )
    names = dict.fromkeys([host, "localhost", *settings.service_hosts])
    return Listening(host, tuple(names), cert, key, notice)
