"""Static facts of a tag the server serves beside its value: the instrument range and
units of an analog tag (:class:`TagMeta`), and what the historian says of its
compression (:class:`CompressionInfo`), each made from the properties as read."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["CompressionInfo", "TagMeta", "compression_info", "tag_meta"]


@dataclass(frozen=True)
class TagMeta:
    """Static facts of an analog tag: instrument range and units."""

    eu_range: tuple[float, float] | None
    units: str


@dataclass(frozen=True)
class CompressionInfo:
    """What the server says about a tag's historian compression (``None``: not said)."""

    compressing: bool | None
    comp_dev: float | None
    exception_deviation: float | None


def tag_meta(eu_range: Any, units: Any) -> TagMeta:
    """The facts from an ``EURange`` (a Range, or ``None`` when the server has none) and
    an ``EngineeringUnits`` (an EUInformation, or ``None``) property's values."""
    try:
        rng = (float(eu_range.Low), float(eu_range.High)) if eu_range is not None else None
    except (AttributeError, TypeError, ValueError):
        rng = None  # not a Range: no instrument range to go by
    text = str(getattr(getattr(units, "DisplayName", None), "Text", "") or "")
    return TagMeta(rng, text)


def compression_info(compressing: Any, comp_dev: Any, exception_deviation: Any) -> CompressionInfo:
    """The facts from the ``Compressing`` and ``CompDev`` vendor properties and the HA
    Configuration's ``ExceptionDeviation`` (each ``None`` when the server has none)."""
    return CompressionInfo(
        bool(compressing) if compressing is not None else None,
        float(comp_dev) if comp_dev is not None else None,
        float(exception_deviation) if exception_deviation is not None else None,
    )
