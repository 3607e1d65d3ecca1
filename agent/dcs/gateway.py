"""The one write gateway to the DCS. Only the guard (:mod:`agent.run.guard`) calls it.

A write uses the node's own VariantType (read once per node), carries no client
timestamps, and is read back and compared. The server's refusal becomes
:class:`~agent.errors.PlantRejectedError` with the status name; a failed or lost
connection :class:`~agent.errors.TransportError`. ``write_values`` is not atomic and is
not used: one node per request.
"""

from __future__ import annotations

import asyncio
import math

from asyncua import ua
from asyncua.ua import uaerrors

from agent.dcs.client import DcsClient
from agent.errors import PlantRejectedError, TransportError

__all__ = ["WriteGateway"]


class WriteGateway:
    """Writes through a connected :class:`DcsClient`; also the guard's two reads.

    Parameters
    ----------
    client
        A connected client.
    """

    def __init__(self, client: DcsClient) -> None:
        self._client = client
        self._vtypes: dict[str, ua.VariantType] = {}

    async def current(self, node: str) -> float:
        """The node's value now, NaN when its status is bad."""
        return (await self._client.read([node]))[node].value

    async def mode(self, loop: str) -> int:
        """The loop's mode number now (-1 when it cannot be read good)."""
        r = (await self._client.read([f"{loop}.MODE"]))[f"{loop}.MODE"]
        return int(r.value) if r.good and math.isfinite(r.value) else -1

    async def _vtype(self, node: str) -> ua.VariantType:
        if node not in self._vtypes:
            dv = (await self._client._read_raw([self._client.node(node)]))[0]
            if dv.Value is None or not dv.StatusCode.is_good():
                raise PlantRejectedError(node, dv.StatusCode.name, "reading its type")
            self._vtypes[node] = dv.Value.VariantType
        return self._vtypes[node]

    async def write(self, node: str, value: float) -> float:
        """Write one value with the node's VariantType and return the value read back.

        Raises
        ------
        PlantRejectedError
            The server answered with a bad status (mode forbids it, out of range, ...),
            or the read-back differs from what was written.
        TransportError
            The request could not be sent or answered.
        """
        vtype = await self._vtype(node)
        cast: float | int = (
            round(value) if vtype in (ua.VariantType.Int32, ua.VariantType.Int16) else value
        )
        dv = ua.DataValue(ua.Variant(cast, vtype))  # no Source/Server timestamps
        client = self._client._require()
        try:
            async with asyncio.timeout(self._client._timeout):
                await client.get_node(self._client.node(node)).write_value(dv)
        except uaerrors.UaStatusCodeError as exc:
            raise PlantRejectedError(node, type(exc).__name__, f"write {value:g}") from None
        except (OSError, TimeoutError, ConnectionError) as exc:
            self._client.lost.set()
            raise TransportError(f"{node}: write not confirmed ({exc or 'timed out'})") from None
        back = await self.current(node)
        if not (math.isfinite(back) and abs(back - float(cast)) <= 1e-9 * max(abs(back), 1.0)):
            raise PlantRejectedError(node, "ReadBackMismatch", f"wrote {value:g}, read {back:g}")
        return back
