"""An OPC UA server hung after its accept: it takes connections and never answers."""

from __future__ import annotations

import asyncio
from types import TracebackType


class Silent:
    """A TCP server on loopback that reads until the peer closes and sends nothing, for
    the ``async with`` block (``endpoint`` its ``opc.tcp://`` address)."""

    def __init__(self) -> None:
        self.accepted = asyncio.Event()
        self.closed = asyncio.Event()  # a client let its connection go
        self.endpoint = ""
        self._writers: list[asyncio.StreamWriter] = []
        self._server: asyncio.Server | None = None

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers.append(writer)
        self.accepted.set()
        try:
            while await reader.read(4096):
                pass  # the Hello, unanswered
        except ConnectionError:
            pass  # a reset is the client letting go too
        self.closed.set()
        writer.close()

    async def __aenter__(self) -> Silent:
        self._server = await asyncio.start_server(self._serve, "127.0.0.1", 0)
        self.endpoint = f"opc.tcp://127.0.0.1:{self._server.sockets[0].getsockname()[1]}"
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._server is None:
            return
        self._server.close()
        for writer in self._writers:  # a connection a client left open: its close waits
            writer.transport.abort()
        await self._server.wait_closed()
