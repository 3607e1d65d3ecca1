"""A fault-injecting TCP proxy between an OPC UA client and server, driven by the test.

The agent talks to the simulated server through it (``endpoint`` instead of the
server's). Each accepted client connection is a :class:`Link` with a pipe each way; the
test, not a timer of the proxy's, decides what a pipe does with the OPC UA messages it
carries (whole messages, framed by their 8-byte header):

- ``pass`` them on (the default), after ``latency_s`` when one is set;
- ``hold`` them: kept, in order, and nothing of them reaches the other side — a link
  blackholed while both TCP connections stay open, as a stalled route leaves them;
- :meth:`Link.release` the held ones, in order (a TCP retransmission that gets through
  after the client gave up), or :meth:`Link.reset` the link (both sides closed, the held
  ones dropped).

:meth:`FaultProxy.hold_from` arms a trigger: from the first client message that matches
(a WriteRequest, say), that message and everything after it on that link, both ways, are
held. :meth:`FaultProxy.refuse` refuses new connections. Only loopback addresses.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from asyncua import ua

__all__ = ["WRITE_REQUEST", "FaultProxy", "Link", "is_request"]

#: The binary encoding ids of the requests a trigger may look for.
WRITE_REQUEST = ua.ObjectIds.WriteRequest_Encoding_DefaultBinary
READ_REQUEST = ua.ObjectIds.ReadRequest_Encoding_DefaultBinary
_HEADER = 8  # message type (3), chunk type (1), size (uint32)
_BODY_AT = 24  # header, channel id, token id, sequence number, request id


def is_request(message: bytes, type_id: int) -> bool:
    """Whether an unencrypted OPC UA message (a whole chunk) is a request of ``type_id``
    (a four-byte NodeId in namespace 0 at the start of its body)."""
    if message[:3] != b"MSG" or len(message) < _BODY_AT + 4:
        return False
    return message[_BODY_AT : _BODY_AT + 4] == b"\x01\x00" + struct.pack("<H", type_id)


@dataclass
class _Pipe:
    """One direction of a link."""

    writer: asyncio.StreamWriter
    mode: str = "pass"  # pass | hold
    latency_s: float = 0.0
    held: list[bytes] = field(default_factory=list)
    delivered: int = 0  # messages passed on

    async def carry(self, message: bytes) -> None:
        if self.mode == "hold":
            self.held.append(message)
            return
        if self.latency_s > 0:
            await asyncio.sleep(self.latency_s)
        self.writer.write(message)
        await self.writer.drain()
        self.delivered += 1


@dataclass
class Link:
    """One client connection through the proxy: ``up`` carries client -> server, ``down``
    server -> client."""

    up: _Pipe
    down: _Pipe
    tasks: list[asyncio.Task[None]] = field(default_factory=list)
    closed: bool = False

    def hold(self) -> None:
        """Blackhole the link both ways (both connections stay open)."""
        self.up.mode = self.down.mode = "hold"

    @property
    def held(self) -> int:
        """Messages held so far (both ways)."""
        return len(self.up.held) + len(self.down.held)

    async def release(self) -> None:
        """Deliver the held messages in order, then pass again."""
        for pipe in (self.up, self.down):
            held, pipe.held = pipe.held, []
            pipe.mode = "pass"
            for message in held:
                with contextlib.suppress(ConnectionError):
                    pipe.writer.write(message)
                    await pipe.writer.drain()
                    pipe.delivered += 1

    async def reset(self) -> None:
        """Close both connections; what was held is dropped."""
        self.closed = True
        self.up.held.clear()
        self.down.held.clear()
        for pipe in (self.up, self.down):
            pipe.writer.close()
        for task in self.tasks:
            task.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)


async def _message(reader: asyncio.StreamReader) -> bytes:
    head = await reader.readexactly(_HEADER)
    (size,) = struct.unpack("<I", head[4:8])
    return head + await reader.readexactly(max(size - _HEADER, 0))


class FaultProxy:
    """Listens on a loopback port and forwards to ``target`` (``host``, ``port``).

    Parameters
    ----------
    target_host, target_port
        The server's address (loopback).
    path
        The endpoint's path, for :attr:`endpoint`.
    """

    def __init__(self, target_host: str, target_port: int, path: str = "/stepagent/sim") -> None:
        if target_host not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError(f"the proxy forwards to loopback only, not {target_host!r}")
        self._target = (target_host, target_port)
        self._path = path
        self._server: asyncio.Server | None = None
        self.links: list[Link] = []
        self.refusing = False
        self.latency_s = 0.0  # each way, for links made from now on and the open ones
        self._trigger: Callable[[bytes], bool] | None = None
        self._then: Callable[[], None] | None = None
        self.triggered: asyncio.Event = asyncio.Event()
        self.port = 0

    @property
    def endpoint(self) -> str:
        """The endpoint a client connects to instead of the server's."""
        return f"opc.tcp://127.0.0.1:{self.port}{self._path}"

    async def start(self) -> None:
        """Start listening on a free loopback port."""
        self._server = await asyncio.start_server(self._accept, "127.0.0.1", 0)
        self.port = self._server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        """Close every link and stop listening."""
        for link in list(self.links):
            await link.reset()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    async def __aenter__(self) -> FaultProxy:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    def hold_from(
        self, matches: Callable[[bytes], bool], then: Callable[[], None] | None = None
    ) -> None:
        """From the first client message that ``matches`` on, hold that link both ways
        (and call ``then``, e.g. to refuse new connections from that moment)."""
        self.triggered.clear()
        self._trigger = matches
        self._then = then

    def refuse(self, refusing: bool = True) -> None:
        """Refuse (close at once) new connections, or accept them again."""
        self.refusing = refusing

    def set_latency(self, seconds: float) -> None:
        """Delay every message by ``seconds`` each way, on every link."""
        self.latency_s = seconds
        for link in self.links:
            link.up.latency_s = link.down.latency_s = seconds

    @property
    def live(self) -> list[Link]:
        """The links not reset."""
        return [link for link in self.links if not link.closed]

    async def _accept(self, creader: asyncio.StreamReader, cwriter: asyncio.StreamWriter) -> None:
        if self.refusing:
            cwriter.close()
            return
        try:
            sreader, swriter = await asyncio.open_connection(*self._target)
        except OSError:
            cwriter.close()
            return
        link = Link(
            _Pipe(swriter, latency_s=self.latency_s), _Pipe(cwriter, latency_s=self.latency_s)
        )
        self.links.append(link)
        link.tasks = [
            asyncio.create_task(self._pump(creader, link.up, link, upward=True)),
            asyncio.create_task(self._pump(sreader, link.down, link, upward=False)),
        ]

    async def _pump(
        self, reader: asyncio.StreamReader, pipe: _Pipe, link: Link, *, upward: bool
    ) -> None:
        try:
            while True:
                message = await _message(reader)
                if upward and self._trigger is not None and self._trigger(message):
                    self._trigger = None
                    link.hold()
                    self.triggered.set()
                    if self._then is not None:
                        self._then()
                await pipe.carry(message)
        except (asyncio.IncompleteReadError, ConnectionError, OSError):
            pass
        finally:
            if pipe.mode == "pass" and not link.closed:
                # The other side closed: pass the close on (a held link keeps it open).
                pipe.writer.close()
