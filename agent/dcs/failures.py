"""How the lower layers' failures of a service call become the project's: one table
(:func:`translated`), and the failures it sorts (:data:`TRANSPORT_FAILURES`, the
network's; :data:`SESSION_GONE`, a server's word that the session is gone)."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Iterator

from asyncua.ua import uaerrors

from agent.errors import PlantRejectedError, TransportError

__all__ = ["SESSION_GONE", "TRANSPORT_FAILURES", "translated"]

#: What the network (and asyncio's timeouts) raise when a call is not answered.
TRANSPORT_FAILURES: tuple[type[BaseException], ...] = (OSError, TimeoutError, ConnectionError)
#: Bad statuses that say the session or its channel is gone, not that the server refused
#: the request: the connection is lost, and reconnecting (a new session) is the cure.
SESSION_GONE: tuple[type[uaerrors.UaStatusCodeError], ...] = (
    uaerrors.BadSessionIdInvalid,
    uaerrors.BadSessionClosed,
    uaerrors.BadSessionNotActivated,
    uaerrors.BadSecureChannelIdInvalid,
    uaerrors.BadSecureChannelClosed,
    uaerrors.BadSecureChannelTokenUnknown,
    uaerrors.BadTcpSecureChannelUnknown,
    uaerrors.BadConnectionClosed,
    uaerrors.BadNotConnected,
    uaerrors.BadServerNotConnected,
    uaerrors.BadCommunicationError,
    uaerrors.BadServerHalted,
    uaerrors.BadShutdown,
    uaerrors.BadDisconnect,
)


@contextlib.contextmanager
def translated(
    endpoint: str, lost: asyncio.Event, what: str, node: str = "", *, marks_lost: bool = True
) -> Iterator[None]:
    """asyncua's and the network's failures of one service call, as the project's
    (one table, as httpx's ``map_httpcore_exceptions``):

    ========================================== ==========================================
    lower layer                                project
    ========================================== ==========================================
    a Bad status saying the session or its     :class:`TransportError`, and the
    channel is gone (:data:`SESSION_GONE`)     connection is marked lost (a new session
                                               is the cure, not giving up)
    ``UaStatusCodeError`` (a typed Bad status) :class:`PlantRejectedError` (node, status,
                                               what): the server answered, and refused
    ``OSError``, ``TimeoutError``,             :class:`TransportError` ("endpoint: what
    ``ConnectionError``                        failed (reason)"), and the connection is
                                               marked lost
    ========================================== ==========================================

    Parameters
    ----------
    endpoint
        The server's endpoint URL, for the messages.
    lost
        The connection's lost flag, set on a transport failure or a session gone.
    what
        The call, in words (``read``, ``history read``).
    node
        What it was about, for a refusal (default the endpoint).
    marks_lost
        Whether a transport failure marks the connection lost (a bystander's read,
        as the data recorded beside a return, leaves that to the return's own calls).
    """
    try:
        yield
    except SESSION_GONE as exc:
        if marks_lost:
            lost.set()
        raise TransportError(
            f"{endpoint}: {what} failed (the server says {type(exc).__name__}: the session is gone)"
        ) from None
    except uaerrors.UaStatusCodeError as exc:
        raise PlantRejectedError(node or endpoint, type(exc).__name__, what) from None
    except TRANSPORT_FAILURES as exc:
        if marks_lost:
            lost.set()
        raise TransportError(f"{endpoint}: {what} failed ({exc or 'timed out'})") from None
