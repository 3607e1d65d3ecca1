"""Client writes of plant values, sent to the plant under the DCS rules: a write the
tag does not allow is answered ``BadNotWritable``, a value of another VariantType than
the node's ``BadTypeMismatch``, and the plant's outcome as its status
(:data:`OUTCOME_STATUS`: ``BadNotWritable`` for a mode's refusal, ``BadOutOfRange``)."""

from __future__ import annotations

from collections.abc import Awaitable, Callable

from asyncua import ua
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.server.address_space import AddressSpace, AttributeService

from agent.sim.plant import TagInfo, WriteOutcome
from agent.sim.served import ServedLayout

__all__ = ["OUTCOME_STATUS", "PlantAttributeService"]

#: The status a client's write is answered with, for each of the plant's outcomes.
OUTCOME_STATUS = {
    WriteOutcome.OK: ua.StatusCodes.Good,
    WriteOutcome.NOT_WRITABLE: ua.StatusCodes.BadNotWritable,
    WriteOutcome.OUT_OF_RANGE: ua.StatusCodes.BadOutOfRange,
    WriteOutcome.UNKNOWN: ua.StatusCodes.BadNodeIdUnknown,
}
_ADMIN = User(role=UserRole.Admin)  # the base class's default caller (server-side writes)


class PlantAttributeService(AttributeService):  # type: ignore[misc]  # asyncua is Any to mypy
    """Attribute service that sends writes of plant values to the plant."""

    def __init__(
        self,
        aspace: AddressSpace,
        tags: dict[ua.NodeId, TagInfo],
        on_write: Callable[[TagInfo, float], Awaitable[ua.StatusCode]],
        layout: ServedLayout,
    ) -> None:
        super().__init__(aspace)
        self._tags = tags
        self._on_write = on_write
        self._layout = layout

    async def write(self, params: ua.WriteParameters, user: User = _ADMIN) -> list[ua.StatusCode]:
        results: list[ua.StatusCode] = []
        for wv in params.NodesToWrite:
            info = self._tags.get(wv.NodeId)
            if info is None or wv.AttributeId != ua.AttributeIds.Value:
                results.extend(await super().write(ua.WriteParameters([wv]), user))
                continue
            results.append(await self._write_plant_value(info, wv))
        return results

    async def _write_plant_value(self, info: TagInfo, wv: ua.WriteValue) -> ua.StatusCode:
        if not info.writable:
            return ua.StatusCode(ua.StatusCodes.BadNotWritable)
        if wv.IndexRange:
            return ua.StatusCode(ua.StatusCodes.BadIndexRangeInvalid)
        variant = wv.Value.Value if wv.Value is not None else None
        vtype = self._layout.variant_type(info)
        if variant is None or variant.VariantType != vtype or variant.is_array:
            return ua.StatusCode(ua.StatusCodes.BadTypeMismatch)
        return await self._on_write(info, float(variant.Value))
