"""The session requests go out on (:class:`SessionInfo`), the end of a connection
known to be lost (:func:`reset`): its socket dropped at once, nothing more sent on it,
and asyncua's guess that a quiet subscription is dead turned off
(:func:`no_stale_recreate`)."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import struct
from dataclasses import dataclass

from asyncua import Client

__all__ = ["SessionInfo", "no_stale_recreate", "reset"]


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


def no_stale_recreate(client: Client) -> None:
    """Stop asyncua's stale-subscription watchdog on a connected ``client``.

    asyncua (2.1) deletes and re-creates a subscription from which no publish came for
    ``max(1.5 * requested interval * requested keep-alive count, 1 s)``. The watch of the
    modes and MVs asks for a publishing interval of 0 (every change at once), which a
    server may keep (asyncua's does): it then publishes on a change only and sends no
    keep-alive, so every quiet second of the watched nodes reads as "stale" and the
    subscription is torn down and rebuilt, an operator's change inside that gap is
    lost, and a re-create the server refused would be taken for a lost connection (a
    test on the lost-connection path for nodes that only stood still). The watch knows
    when a notification is due (a scan read newer than what it has seen) and bounds its
    wait for it; a subscription the server ends is told by its status change, and a
    lost session by the connection's own probe.
    """
    task = client._stale_watchdog_task  # asyncua's own; no public switch (2.1)
    if task is not None:
        task.cancel()
