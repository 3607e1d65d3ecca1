"""A history read's DataValues as arrays, at the DCS edge: by the rules a single reading
is made by, whatever the server sent."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta

import numpy as np
from asyncua import ua

from agent.dcs.reading import reading_of, samples_of
from agent.records.samples import as_datetime64

T0 = datetime(2026, 1, 5, 6, 0, tzinfo=UTC)


def test_history_data_values_become_the_arrays_their_readings_would() -> None:
    """Good numbers, a bad status, a Good string, NaN and null, an integer, a value with
    no source timestamp: each value, good flag and time as :func:`reading_of` makes it."""
    bad = ua.StatusCode(ua.StatusCodes.BadSensorFailure)
    raw = [
        ua.DataValue(ua.Variant(1.5, ua.VariantType.Double), SourceTimestamp=T0),
        ua.DataValue(ua.Variant(9.0, ua.VariantType.Double), bad, SourceTimestamp=T0),
        ua.DataValue(ua.Variant("AUTO"), SourceTimestamp=T0 + timedelta(seconds=1)),
        ua.DataValue(ua.Variant(float("nan")), SourceTimestamp=T0 + timedelta(seconds=2)),
        ua.DataValue(ua.Variant(None), SourceTimestamp=T0 + timedelta(seconds=3)),
        ua.DataValue(ua.Variant(16, ua.VariantType.Int32), SourceTimestamp=T0),
        ua.DataValue(ua.Variant(2.0, ua.VariantType.Double)),
        ua.DataValue(
            ua.Variant(3.25, ua.VariantType.Float),
            SourceTimestamp=T0 + timedelta(microseconds=1_500_001),
        ),
    ]
    got = samples_of(raw)
    want = [reading_of(dv) for dv in raw]
    assert got.good.tolist() == [r.good for r in want]
    np.testing.assert_array_equal(got.values, [r.value for r in want])
    assert got.good.tolist() == [True, False, False, False, False, True, True, True]
    assert got.stamped().tolist() == [r.source_time is not None for r in want]
    for t, r in zip(got.times, want, strict=True):
        if r.source_time is not None:
            assert t == as_datetime64(r.source_time)
    # The times from an origin are exactly timedelta's (microseconds kept).
    assert got.seconds_from(T0)[-1] == 1.500001
    assert got.seconds_from(T0)[-2] == 0.0  # no timestamp: the origin's row
    assert math.isnan(got.values[1])


def test_an_empty_history_read_is_empty_samples() -> None:
    got = samples_of([])
    assert len(got) == 0
    assert got.times.dtype == np.dtype("datetime64[us]")
