"""The session requests go out on (:class:`SessionInfo`), and the end of a connection
known to be lost (:func:`reset`): its socket dropped at once, nothing more sent on it."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import struct
from dataclasses import dataclass

from asyncua import Client

__all__ = ["SessionInfo", "reset"]


@dataclass(frozen=True)
class SessionInfo:
    """The OPC UA session requests go out on now, as far as a late write is concerned.

    Attributes
    ----------
    epoch
        Which connection of the client this is (1 for the first; each connect makes a
        new channel and session, so a new epoch).
    timeout_s
        The session timeout the server granted (its revised ``SessionTimeout``), s: once
        no request has reached it for this long, a server closes the session and refuses
        anything still arriving on it.
    """

    epoch: int
    timeout_s: float


def reset(client: Client) -> None:
    """Drop a client's TCP connection at once, RST and no retransmission of what the
    kernel still holds (see :meth:`DcsClient.close`); its tasks are left to end."""
    protocol = getattr(client.uaclient, "protocol", None)
    transport = getattr(protocol, "transport", None)
    if transport is None:
        return
    sock = transport.get_extra_info("socket")
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    transport.abort()
    for name in ("_supervisor_task", "_stale_watchdog_task", "_renew_channel_task"):
        task = getattr(client, name, None)
        if isinstance(task, asyncio.Task) and not task.done():
            task.cancel()
