"""A HistoryRead response's DataValues decoded straight into arrays (:class:`Samples`),
without asyncua's object per value.

asyncua decodes each DataValue of a history read into a Python dataclass with a Variant,
a StatusCode and two datetimes: 9-17 µs a value on the client, so a month of 20 tags
stored each second (52 million values) is a 9-16 minute read before anything is searched.
Here the response's ``HistoryData`` is read off the wire with NumPy: when every DataValue
of a chunk is laid out alike (the same encoding mask, the same scalar type — a
historian's usual answer) as one structured array, else one value at a time with
:mod:`struct`. Only the SourceTimestamp, the status and the value are kept, by the rules of
:func:`agent.dcs.reading.samples_of`, which this must agree with value for value.

Anything else — a HistoryModifiedData, an array or a string value, a malformed body — is
not guessed at: :func:`decode` returns ``None`` and the caller decodes the response with
asyncua. The order of the timestamps and picoseconds after the status does not matter
here (asyncua writes the server timestamp before the source picoseconds, the
specification after): the source timestamp comes first of them either way, and the
record's length is the sum of the fields its mask says are there.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from asyncua import ua
from asyncua.common.utils import Buffer
from asyncua.ua.ua_binary import struct_from_binary
from asyncua.ua.uatypes import MAX_OPC_FILETIME

from agent.records.samples import TIME_UNIT, Samples

__all__ = ["HistoryChunk", "decode"]

_HISTORY_DATA = ua.ObjectIds.HistoryData_Encoding_DefaultBinary

#: Scalar Variant types whose value is a number, by type id: their struct format,
#: little-endian (a Boolean read as its byte: any but 0 is 1, as asyncua reads it).
_NUMERIC = {
    1: "B",
    2: "b",
    3: "B",
    4: "h",
    5: "H",
    6: "i",
    7: "I",
    8: "q",
    9: "Q",
    10: "f",
    11: "d",
}

_VALUE, _STATUS, _SOURCE_TIME, _SERVER_TIME, _SOURCE_PS, _SERVER_PS = 1, 2, 4, 8, 16, 32
_GOOD_MASK = 0xC0000000  # a status is Good when its two top bits are 00
_BOOLEAN = 1
_UNSENT = np.iinfo(np.int64).min  # a source time the server did not send
_EPOCH = np.datetime64("1601-01-01T00:00:00", "us")  # the FILETIME epoch
_LATEST = np.datetime64("9999-12-31T23:59:59", "us")  # where asyncua clamps a later one


@dataclass(frozen=True)
class HistoryChunk:
    """One node's result of a HistoryRead, decoded.

    Attributes
    ----------
    status
        The result's status code (its value; Good is 0).
    continuation
        The continuation point, ``None`` when the server has no more.
    samples
        The values as arrays.
    """

    status: int
    continuation: bytes | None
    samples: Samples


class _NotPlainError(Exception):
    """The body holds what only asyncua should decode (caught in :func:`decode`)."""


def decode(data: bytes) -> tuple[ua.ResponseHeader, list[HistoryChunk]] | None:
    """A HistoryReadResponse's header and results, from its binary body (the type id
    first, as the session hands it to asyncua's decoder).

    Parameters
    ----------
    data
        The response's bytes.

    Returns
    -------
    tuple or None
        The header and one :class:`HistoryChunk` per node read; ``None`` when the body
        holds anything but plain HistoryData of scalar numbers (decode it with asyncua).
    """
    view = memoryview(data)
    try:
        at, type_id = _nodeid(view, 0)
        if type_id != ua.ObjectIds.HistoryReadResponse_Encoding_DefaultBinary:
            return None
        buf = Buffer(bytes(data), at)
        header = struct_from_binary(ua.ResponseHeader, buf)
        rest = memoryview(bytes(buf))  # after the header (one copy of the reply)
        at, n_results = _int32(rest, 0)
        chunks = []
        for _ in range(max(n_results, 0)):
            chunk, at = _result(rest, at)
            chunks.append(chunk)
    except (_NotPlainError, struct.error, ValueError, IndexError, ua.UaError):
        return None
    return header, chunks


def _int32(view: memoryview, at: int) -> tuple[int, int]:
    (value,) = struct.unpack_from("<i", view, at)
    return at + 4, int(value)


def _nodeid(view: memoryview, at: int) -> tuple[int, int]:
    """A numeric NodeId of namespace 0 (a type id), and where it ends; ``_NotPlainError`` for
    any other."""
    kind = view[at]
    if kind == 0:  # two bytes: the id in one
        return at + 2, int(view[at + 1])
    if kind == 1:  # four bytes: namespace (one byte), id (two)
        ns, ident = struct.unpack_from("<BH", view, at + 1)
        return (at + 4, int(ident)) if ns == 0 else _refused(f"a type id of namespace {ns}")
    if kind == 2:  # numeric: namespace (two bytes), id (four)
        ns, ident = struct.unpack_from("<HI", view, at + 1)
        return (at + 7, int(ident)) if ns == 0 else _refused(f"a type id of namespace {ns}")
    return _refused(f"a type id encoded as {kind}")


def _refused(why: str) -> tuple[int, int]:
    raise _NotPlainError(why)


def _result(view: memoryview, at: int) -> tuple[HistoryChunk, int]:
    """One HistoryReadResult: its status, continuation point and HistoryData."""
    (status,) = struct.unpack_from("<I", view, at)
    at, length = _int32(view, at + 4)
    continuation = None
    if length >= 0:
        continuation = bytes(view[at : at + length])
        at += length
    at, type_id = _nodeid(view, at)
    encoding = view[at]
    at += 1
    if encoding == 0:  # no body: no values (a Bad result)
        return HistoryChunk(int(status), continuation, Samples.empty()), at
    if type_id != _HISTORY_DATA or encoding != 1:
        raise _NotPlainError("not HistoryData")
    at, body_length = _int32(view, at)
    body = view[at : at + body_length]
    if body_length < 4 or len(body) != body_length:
        raise _NotPlainError("a body shorter than it says")
    return HistoryChunk(int(status), continuation, _data_values(body)), at + body_length


def _data_values(body: memoryview) -> Samples:
    """A HistoryData body (an array of DataValues) as Samples."""
    _, n = _int32(body, 0)
    if n <= 0:
        return Samples.empty()
    uniform = _uniform(body, n)
    if uniform is not None:
        return uniform
    return _one_by_one(body, n)


def _layout(mask: int, vtype: int) -> np.dtype[np.void]:
    """The structured dtype of a DataValue with encoding ``mask`` and Variant type
    ``vtype`` (``_NotPlainError`` for a value that is no scalar number)."""
    fields: list[tuple[str, str]] = [("mask", "u1")]
    if mask & _VALUE:
        fields.append(("vtype", "u1"))
        if vtype != 0:
            fields.append(("value", "<" + _format(vtype)))
    if mask & _STATUS:
        fields.append(("status", "<u4"))
    if mask & _SOURCE_TIME:
        fields.append(("source", "<i8"))
    for bit, name, fmt in (
        (_SERVER_TIME, "server", "<i8"),
        (_SOURCE_PS, "source_ps", "<u2"),
        (_SERVER_PS, "server_ps", "<u2"),
    ):
        if mask & bit:
            fields.append((name, fmt))
    return np.dtype(fields)


def _format(vtype: int) -> str:
    """The struct format of a scalar Variant of type ``vtype`` (a Boolean as its byte)."""
    if vtype & 0xC0:
        raise _NotPlainError("an array value")
    fmt = _NUMERIC.get(vtype)
    if fmt is None:
        raise _NotPlainError(f"a value of Variant type {vtype}")
    return fmt


def _uniform(body: memoryview, n: int) -> Samples | None:
    """The DataValues as one structured array, when every one is laid out as the first
    (``None`` otherwise)."""
    mask = body[4]
    if mask & ~0x3F:
        raise _NotPlainError("an unknown encoding mask")
    vtype = body[5] if mask & _VALUE else 0
    dtype = _layout(mask, vtype)
    if 4 + n * dtype.itemsize != len(body):
        return None
    records = np.frombuffer(body, dtype=dtype, count=n, offset=4)
    if np.any(records["mask"] != mask):
        return None
    if mask & _VALUE and np.any(records["vtype"] != vtype):
        return None
    values = np.full(n, np.nan)
    if mask & _VALUE and vtype != 0:
        raw = records["value"]
        values = (raw != 0).astype(np.float64) if vtype == _BOOLEAN else raw.astype(np.float64)
    status = records["status"] if mask & _STATUS else np.zeros(n, dtype=np.uint32)
    source = records["source"] if mask & _SOURCE_TIME else np.full(n, _UNSENT, dtype=np.int64)
    return _samples(source, values, status)


def _one_by_one(body: memoryview, n: int) -> Samples:
    """The DataValues one at a time (a chunk whose layout changes from value to value)."""
    values = np.full(n, np.nan)
    status = np.zeros(n, dtype=np.uint32)
    source = np.full(n, _UNSENT, dtype=np.int64)
    at = 4
    for i in range(n):
        mask = body[at]
        at += 1
        if mask & ~0x3F:
            raise _NotPlainError("an unknown encoding mask")
        if mask & _VALUE:
            vtype = body[at]
            at += 1
            if vtype != 0:
                fmt = _format(vtype)
                (raw,) = struct.unpack_from("<" + fmt, body, at)
                values[i] = float(raw != 0) if vtype == _BOOLEAN else float(raw)
                at += struct.calcsize(fmt)
        if mask & _STATUS:
            (status[i],) = struct.unpack_from("<I", body, at)
            at += 4
        if mask & _SOURCE_TIME:
            (source[i],) = struct.unpack_from("<q", body, at)
            at += 8
        at += 8 * bool(mask & _SERVER_TIME) + 2 * bool(mask & _SOURCE_PS)
        at += 2 * bool(mask & _SERVER_PS)
    if at != len(body):
        raise _NotPlainError("a body longer or shorter than its values")
    return _samples(source, values, status)


def _samples(
    source: npt.NDArray[np.int64], values: npt.NDArray[np.float64], status: npt.NDArray[np.uint32]
) -> Samples:
    """Samples by :func:`~agent.dcs.reading.samples_of`'s rules: a Good status without a
    finite number is bad; a source time (FILETIME ticks) as asyncua makes it (from year
    10000: the end of 9999), NaT where none was sent (:data:`_UNSENT`) or a null one (at
    or before the epoch)."""
    good = ((status & _GOOD_MASK) == 0) & np.isfinite(values)
    ticks = np.clip(source, 0, None) // 10
    times = _EPOCH + ticks.astype("timedelta64[us]")
    times = np.where(source >= MAX_OPC_FILETIME, _LATEST, times)
    # None sent, or a null one (at or before 1601-01-01, the DateTime 0 some stacks send
    # for a value they have no time for): no time, as samples_of has it.
    times = np.where(ticks <= 0, np.datetime64("NaT", "us"), times)
    return Samples(times.astype(TIME_UNIT), np.where(good, values, np.nan), good)
