"""Engineering units as OPC UA ``EUInformation`` (UNECE Recommendation 20 codes)."""

from __future__ import annotations

from asyncua import ua

__all__ = ["UNECE_CODES", "eu_information"]

UNECE_NAMESPACE = "http://www.opcfoundation.org/UA/units/un/cefact"

#: Display name -> (UNECE common code, description).
UNECE_CODES: dict[str, tuple[str, str]] = {
    "degC": ("CEL", "degree Celsius"),
    "%": ("P1", "percent"),
    "t/h": ("E18", "tonne per hour"),
    "kg/h": ("E93", "kilogram per hour"),
    "m3/h": ("MQH", "cubic metre per hour"),
    "bar": ("BAR", "bar"),
    "kPa": ("KPA", "kilopascal"),
    "s": ("SEC", "second"),
    "mm": ("MMT", "millimetre"),
    "": ("C62", "one"),
}


def _unit_id(code: str) -> int:
    uid = 0
    for ch in code:
        uid = (uid << 8) | ord(ch)
    return uid


def eu_information(units: str) -> ua.EUInformation:
    """EUInformation for a display unit; unknown units get UnitId -1 and the text as given.

    Parameters
    ----------
    units
        Display name as written in the plant file (``degC``, ``%``, ``t/h``...).
    """
    code = UNECE_CODES.get(units)
    display = "°C" if units == "degC" else units
    if code is None:
        return ua.EUInformation(
            NamespaceUri=UNECE_NAMESPACE,
            UnitId=-1,
            DisplayName=ua.LocalizedText(units),
            Description=ua.LocalizedText(units),
        )
    return ua.EUInformation(
        NamespaceUri=UNECE_NAMESPACE,
        UnitId=_unit_id(code[0]),
        DisplayName=ua.LocalizedText(display),
        Description=ua.LocalizedText(code[1]),
    )
