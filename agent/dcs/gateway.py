"""The one write gateway to the DCS. Only the guard (:mod:`agent.run.kernel.guard`) calls it.

A write uses the node's own VariantType (read once per node), carries no client
timestamps, and is read back and compared at the node's own precision
(:meth:`WriteGateway.precision`: its DataType — a Float node holds 24 bits — and its
``ValuePrecision`` property where the server has one). Outcomes are kept apart:

- the server's refusal of the write (a Bad result; an Uncertain one is no refusal)
  becomes :class:`~agent.errors.WriteRejectedError`
  with the status name: the write was not applied (a refused *read* stays a plain
  :class:`~agent.errors.PlantRejectedError`: it says nothing of a write);
- no connection to send it on is :class:`~agent.errors.TransportError`: not sent;
- a write sent whose reply was lost, whose read-back failed, or whose read-back differs
  by more than the node's precision is :class:`~agent.errors.WriteUnconfirmedError`:
  in flight, the MV may hold either value (never a sign of an operator takeover); one
  the server answered ``BadTimeout`` (it stopped waiting for the DCS), as the request's
  fault or as the write's own result (:data:`GAVE_UP`), says so (``timed_out``): it may
  still be made after a read shows it not made.

An integer node is sent the value rounded to a whole number; :meth:`WriteGateway.held`
says so beforehand, so the guard checks the value sent, not the one asked.

``write_values`` is not atomic and is not used: one node per request.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
from asyncua import ua
from asyncua.ua import uaerrors

from agent.dcs.client import SESSION_GONE, TRANSPORT_FAILURES, DcsClient, SessionInfo
from agent.dcs.loops import LoopMap, ModeCheck
from agent.errors import (
    DcsError,
    PlantRejectedError,
    TransportError,
    WriteRejectedError,
    WriteUnconfirmedError,
)

__all__ = ["GAVE_UP", "WriteGateway"]

#: A write's own results that say the server gave up waiting for the device, not that
#: the write was refused: a gateway in front of a DCS answers so while its controller may
#: still take the value (made later, it is the agent's, walked back on the way home).
GAVE_UP = frozenset(
    {
        ua.StatusCodes.BadTimeout,
        ua.StatusCodes.BadRequestTimeout,
        ua.StatusCodes.BadWaitingForResponse,
        ua.StatusCodes.BadCommunicationError,
    }
)

_INTEGER_TYPES = frozenset(
    {
        ua.VariantType.SByte,
        ua.VariantType.Byte,
        ua.VariantType.Int16,
        ua.VariantType.UInt16,
        ua.VariantType.Int32,
        ua.VariantType.UInt32,
        ua.VariantType.Int64,
        ua.VariantType.UInt64,
    }
)


def _cast(vtype: ua.VariantType, value: float) -> float | int:
    """``value`` as it is sent to a node of type ``vtype``: the nearest whole number (half
    to even, Python's :func:`round`) for an integer type, else ``value`` itself."""
    return round(value) if vtype in _INTEGER_TYPES else value


class WriteGateway:
    """Writes through a connected :class:`DcsClient`; also the guard's two reads.

    Parameters
    ----------
    client
        A connected client.
    loops
        The plan's loop map (its mode nodes and coding); default the convention.
    """

    def __init__(self, client: DcsClient, loops: LoopMap | None = None) -> None:
        self._client = client
        self._loops = loops or LoopMap()
        self._vtypes: dict[str, ua.VariantType] = {}
        self._decimals: dict[str, int | None] = {}

    def session(self) -> SessionInfo:
        """The session writes go out on now (the client's)."""
        return self._client.session()

    async def current(self, node: str) -> float:
        """The node's value now, NaN when its status is bad."""
        return (await self._client.read([node]))[node].value

    async def mode(self, loop: str, want: str) -> ModeCheck:
        """The loop's mode now (its actual and, where it has one, target mode node)
        against ``want``, judged by the loop map."""
        nodes = self._loops.loop(loop).mode_nodes
        readings = await self._client.read(nodes) if nodes else {}
        return self._loops.judge(loop, want, readings)

    async def _vtype(self, node: str) -> ua.VariantType:
        if node not in self._vtypes:
            dv = (await self._client._read_raw([self._client.node(node)]))[0]
            if dv.Value is None or not dv.StatusCode.is_good():
                raise PlantRejectedError(node, dv.StatusCode.name, "reading its type")
            self._vtypes[node] = dv.Value.VariantType
        return self._vtypes[node]

    async def _value_precision(self, node: str) -> int | None:
        """The node's ``ValuePrecision`` property (decimal places), when it has one."""
        if node not in self._decimals:
            decimals: int | None = None
            try:
                client = self._client._require()
                async with asyncio.timeout(self._client._timeout):
                    prop = await client.get_node(self._client.node(node)).get_child(
                        ["0:ValuePrecision"]
                    )
                    raw = await prop.read_value()
                if raw is not None and math.isfinite(float(raw)) and 0 <= float(raw) <= 15:
                    decimals = int(raw)
            except (uaerrors.UaError, TypeError, ValueError):
                decimals = None  # no such property: the DataType alone decides
            except TRANSPORT_FAILURES as exc:
                self._client.lost.set()
                raise TransportError(
                    f"{node}: ValuePrecision not read ({exc or 'timed out'})"
                ) from None
            self._decimals[node] = decimals
        return self._decimals[node]

    async def precision(self, node: str, value: float) -> float:
        """The smallest difference the node can tell apart near ``value``, in its units.

        Two values closer than this are the same value as far as the DCS can hold it:
        twice the spacing of the node's type at ``value`` (a Float node: 2⁻²³ relative;
        a Double: 10⁻⁹ relative; an integer: 0.5), or half the last decimal place of its
        ``ValuePrecision`` property when that is coarser.
        """
        vtype = await self._vtype(node)
        scale = max(abs(value), 1.0)
        if vtype is ua.VariantType.Float:
            tol = 2.0 * float(np.spacing(np.float32(scale)))
        elif vtype in _INTEGER_TYPES:
            tol = 0.5
        else:
            tol = 1e-9 * scale
        decimals = await self._value_precision(node)
        if decimals is not None:
            tol = max(tol, 0.5 * 10.0**-decimals)
        return tol

    async def held(self, node: str, value: float) -> float:
        """The value ``node`` holds once ``value`` is written to it, as :meth:`write` sends
        it: rounded to a whole number on an integer node, ``value`` itself otherwise (a
        Float node's own rounding stays within :meth:`precision`).

        Raises
        ------
        PlantRejectedError
            The node's type could not be read.
        TransportError
            There is no connection to read it on.
        """
        return float(_cast(await self._vtype(node), value))

    async def write(self, node: str, value: float) -> float:
        """Write one value with the node's VariantType and return the value read back.

        Raises
        ------
        WriteRejectedError
            The write's own result was a Bad status (mode forbids it, out of range, ...)
            other than one of :data:`GAVE_UP`: the write was not applied (an Uncertain
            result is no refusal: the read-back decides).
        PlantRejectedError
            The node's type could not be read (before anything was sent).
        TransportError
            There is no connection to send it on: not sent.
        WriteUnconfirmedError
            Sent, but the reply was lost or held no one result, the request was answered
            with a service fault (``timed_out`` when the server timed it out: it may
            still be made), its own result was one of :data:`GAVE_UP` (``timed_out``),
            the read-back failed, or
            the value read back differs from the one written by more than the node's
            precision.
        """
        vtype = await self._vtype(node)
        cast = _cast(vtype, value)
        request = ua.WriteValue()
        request.NodeId = self._client.node(node)
        request.AttributeId = ua.AttributeIds.Value
        request.Value = ua.DataValue(ua.Variant(cast, vtype))  # no Source/Server timestamps
        params = ua.WriteParameters()
        params.NodesToWrite = [request]
        client = self._client._require()
        try:
            async with asyncio.timeout(self._client._timeout):
                results = await client.uaclient.write(params)
        except (uaerrors.BadTimeout, uaerrors.BadRequestTimeout) as exc:
            # The server stopped waiting for the DCS, which may make the write later: a
            # read on this session showing it not made proves nothing (the ledger's).
            raise WriteUnconfirmedError(
                node,
                value,
                math.nan,
                f"sent, answered {type(exc).__name__}: it may still be made",
                timed_out=True,
            ) from None
        except uaerrors.UaStatusCodeError as exc:
            # A service fault (BadServerHalted, BadSessionIdInvalid, ...) answers the
            # request, not the write: it may have been applied. One saying the session is
            # gone marks the connection lost, as a read's does: the next try is made on a
            # new session, not on the one the server has closed.
            if isinstance(exc, SESSION_GONE):
                self._client.lost.set()
            raise WriteUnconfirmedError(
                node, value, math.nan, f"sent, answered {type(exc).__name__}"
            ) from None
        except TRANSPORT_FAILURES as exc:
            self._client.lost.set()
            raise WriteUnconfirmedError(
                node, value, math.nan, f"sent, no reply: {exc or 'timed out'}"
            ) from None
        if len(results) != 1:  # a malformed reply: the write may or may not be made
            raise WriteUnconfirmedError(
                node, value, math.nan, f"sent, answered {len(results)} results for one write"
            )
        (status,) = results
        if status.value in GAVE_UP:  # the server stopped waiting: the DCS may still make it
            raise WriteUnconfirmedError(
                node,
                value,
                math.nan,
                f"answered {status.name}: it may still be made",
                timed_out=True,
            )
        if status.is_bad():  # the write's own result: the DCS did not apply it
            raise WriteRejectedError(node, status.name, f"write {value:g}")
        # Good or Uncertain (a gateway's "taken, beyond the EU range", another stack's
        # "accepted, not yet confirmed"): no refusal, so made or in flight — the
        # read-back settles which; never the plant's refusal, or its landing would read
        # as the operator's and be left where the agent put it.
        try:
            back = await self.current(node)
        except DcsError as exc:  # transport or a refused Read: the write did land
            raise WriteUnconfirmedError(node, value, math.nan, f"read-back failed: {exc}") from None
        if not math.isfinite(back):
            raise WriteUnconfirmedError(node, value, math.nan, "read back without a good value")
        if abs(back - float(cast)) > await self.precision(node, float(cast)):
            raise WriteUnconfirmedError(node, value, back, f"read back {back:.10g}")
        return back
