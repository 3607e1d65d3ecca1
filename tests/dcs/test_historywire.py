"""The HistoryRead response decoded straight into arrays agrees with asyncua's decoding
followed by :func:`~agent.dcs.reading.samples_of`, value for value: for every scalar
number type, every status class, values that are NaN, infinite or null, and DataValues
with or without each timestamp, their picoseconds and a status; and it hands back to
asyncua (``None``) what it does not decode."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from asyncua import ua
from asyncua.common.utils import Buffer
from asyncua.ua import VariantType
from asyncua.ua.ua_binary import struct_from_binary, struct_to_binary
from hypothesis import given
from hypothesis import strategies as st

from agent.dcs.historywire import decode
from agent.dcs.reading import samples_of
from agent.records.samples import Samples

T0 = datetime(2026, 12, 1, tzinfo=UTC)
NULL_TIME = datetime(1601, 1, 1, tzinfo=UTC)  # the DateTime 0: no time (samples_of: NaT)
VT = VariantType

#: A scalar of each numeric type, as a strategy of (value, type).
NUMBERS = st.one_of(
    st.tuples(st.floats(allow_nan=True, allow_infinity=True), st.just(VT.Double)),
    st.tuples(st.floats(width=32, allow_nan=True, allow_infinity=True), st.just(VT.Float)),
    st.tuples(st.integers(-(2**31), 2**31 - 1), st.just(VT.Int32)),
    st.tuples(st.integers(0, 2**32 - 1), st.just(VT.UInt32)),
    st.tuples(st.integers(-(2**15), 2**15 - 1), st.just(VT.Int16)),
    st.tuples(st.integers(0, 2**16 - 1), st.just(VT.UInt16)),
    st.tuples(st.integers(-128, 127), st.just(VT.SByte)),
    st.tuples(st.integers(0, 255), st.just(VT.Byte)),
    st.tuples(st.integers(-(2**63), 2**63 - 1), st.just(VT.Int64)),
    st.tuples(st.integers(0, 2**64 - 1), st.just(VT.UInt64)),
    st.tuples(st.booleans(), st.just(VT.Boolean)),
    st.tuples(st.none(), st.just(VT.Null)),
)
STATUSES = st.sampled_from([0, 0x00A20000, 0x40000000, 0x408F0000, 0x80000000, 0x808B0000])


@st.composite
def data_values(
    draw: st.DrawFn, value: st.SearchStrategy[tuple[object, VariantType]]
) -> ua.DataValue:
    """A DataValue with each part there or not."""
    v, vt = draw(value)
    source = draw(
        st.sampled_from([None, NULL_TIME])
        | st.integers(0, 10**12).map(lambda us: T0 + timedelta(microseconds=us))
    )
    server = T0 if draw(st.booleans()) else None
    return ua.DataValue(
        Value=ua.Variant(v, vt) if draw(st.booleans()) or vt is VT.Null else None,
        StatusCode=ua.StatusCode(draw(STATUSES)) if draw(st.booleans()) else None,
        SourceTimestamp=source,
        ServerTimestamp=server,
        SourcePicoseconds=draw(st.integers(0, 9999)) if source and draw(st.booleans()) else None,
        ServerPicoseconds=draw(st.integers(0, 9999)) if server and draw(st.booleans()) else None,
    )


def _response(chunks: list[list[ua.DataValue]], points: list[bytes | None]) -> bytes:
    """A HistoryReadResponse as the server's asyncua would send it."""
    response = ua.HistoryReadResponse()
    for values, point in zip(chunks, points, strict=True):
        result = ua.HistoryReadResult()
        result.ContinuationPoint = point
        result.HistoryData = ua.HistoryData(DataValues=values)
        response.Results.append(result)
    data: bytes = struct_to_binary(response)
    return data


def _asyncua(data: bytes) -> list[Samples]:
    response = struct_from_binary(ua.HistoryReadResponse, Buffer(data))
    return [samples_of(r.HistoryData.DataValues) for r in response.Results]


def _same(ours: Samples, theirs: Samples) -> None:
    np.testing.assert_array_equal(ours.good, theirs.good)
    np.testing.assert_array_equal(ours.values, theirs.values)  # NaN where both NaN
    np.testing.assert_array_equal(ours.times, theirs.times)  # NaT where both NaT
    assert ours.times.dtype == theirs.times.dtype


@given(st.lists(data_values(NUMBERS), max_size=30))
def test_any_mix_of_data_values_decodes_as_asyncua_and_samples_of_do(
    values: list[ua.DataValue],
) -> None:
    """A chunk whose DataValues differ in layout (decoded one at a time)."""
    data = _response([values], [b"next"])
    got = decode(data)
    assert got is not None
    header, (chunk,) = got
    assert header.ServiceResult.is_good()
    assert chunk.continuation == b"next"
    assert chunk.status == 0
    _same(chunk.samples, _asyncua(data)[0])


@given(
    st.sampled_from([VT.Double, VT.Float, VT.Int32, VT.Boolean, VT.UInt64]),
    st.booleans(),
    st.booleans(),
    st.integers(1, 400),
)
def test_a_chunk_laid_out_alike_decodes_as_asyncua_and_samples_of_do(
    vt: VariantType, status: bool, server: bool, n: int
) -> None:
    """A historian's usual chunk (decoded as one array): one type, one mask; the values
    cross a NaN and a Bad status now and then."""
    rng = np.random.default_rng(n)
    numbers = rng.normal(50.0, 10.0, n)
    if vt in (VT.Double, VT.Float):
        numbers[::37] = math.nan

    def python(x: float) -> object:
        if vt is VT.Int32:
            return int(x)
        if vt is VT.UInt64:
            return abs(int(x))
        return x > 50.0 if vt is VT.Boolean else float(x)

    values = [
        ua.DataValue(
            Value=ua.Variant(python(x), vt),
            StatusCode=ua.StatusCode(0x80000000 if i % 41 == 5 else 0) if status else None,
            SourceTimestamp=T0 + timedelta(seconds=i),
            ServerTimestamp=T0 + timedelta(seconds=i, milliseconds=3) if server else None,
        )
        for i, x in enumerate(numbers)
    ]
    data = _response([values], [None])
    got = decode(data)
    assert got is not None
    (chunk,) = got[1]
    assert chunk.continuation is None
    _same(chunk.samples, _asyncua(data)[0])


def test_several_results_each_with_its_continuation_point() -> None:
    """Two nodes' results in one response, in order."""
    first = [ua.DataValue(ua.Variant(1.5, VT.Double), SourceTimestamp=T0)]
    second = [ua.DataValue(ua.Variant(7, VT.Int16), SourceTimestamp=T0)] * 3
    data = _response([first, second], [b"a", None])
    got = decode(data)
    assert got is not None
    chunks = got[1]
    assert [c.continuation for c in chunks] == [b"a", None]
    assert [c.samples.values.tolist() for c in chunks] == [[1.5], [7.0, 7.0, 7.0]]


def test_source_times_outside_a_datetime_are_none_or_clamped_as_the_dcs_edge_has_them() -> None:
    """A FILETIME at or before 1601 (the null DateTime, or less) is no time (NaT), one from
    year 10000 the end of 9999 (as asyncua's datetimes; pandas cannot stamp those, so
    this is checked by itself)."""
    values = [ua.DataValue(ua.Variant(1.0, VT.Double), SourceTimestamp=T0)]
    body = bytearray(_response([values], [None]))
    ticks = int((T0 - NULL_TIME).total_seconds()) * 10**7
    at = bytes(body).index(ticks.to_bytes(8, "little", signed=True))
    for raw, expected in ((-5, "NaT"), (0, "NaT"), (9, "NaT"), (2**62, "9999-12-31T23:59:59")):
        body[at : at + 8] = raw.to_bytes(8, "little", signed=True)
        got = decode(bytes(body))
        assert got is not None
        times = got[1][0].samples.times
        np.testing.assert_array_equal(times, np.array([expected], dtype="datetime64[us]"))


@pytest.mark.parametrize(
    "value",
    [
        ua.Variant("12.5", VT.String),
        ua.Variant([1.0, 2.0], VT.Double),
        ua.Variant(b"x", VT.ByteString),
    ],
    ids=["string", "array", "bytestring"],
)
def test_what_is_no_scalar_number_is_left_to_asyncua(value: ua.Variant) -> None:
    """A String (which samples_of would read as 12.5), an array, a ByteString: ``None``,
    decoded by asyncua instead, whatever else the chunk holds."""
    values = [ua.DataValue(ua.Variant(1.0, VT.Double), SourceTimestamp=T0), ua.DataValue(value)]
    assert decode(_response([values], [None])) is None
    assert decode(_response([values[::-1]], [None])) is None


def test_a_truncated_or_foreign_body_is_left_to_asyncua() -> None:
    """A body cut short, and a response of another service: ``None``."""
    data = _response([[ua.DataValue(ua.Variant(1.0, VT.Double), SourceTimestamp=T0)] * 5], [None])
    assert decode(data[:-9]) is None
    assert decode(struct_to_binary(ua.ReadResponse())) is None
