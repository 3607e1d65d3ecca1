"""The fit's input where a write was sent inside a scan interval: the mean in force over
the interval, from the journal's writes (data.csv holds the value at the row's time)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pandas as pd
import pytest

from agent.run.fits.landing import held_over
from agent.run.record.events import IntentEvent, UnconfirmedEvent, WrittenEvent

T0 = datetime(2026, 1, 5, 6, 0, tzinfo=UTC)
SCAN_S = 6.0


def _data(op: list[float]) -> pd.DataFrame:
    times = [pd.Timestamp(T0 + timedelta(seconds=SCAN_S * k)) for k in range(len(op))]
    return pd.DataFrame({"time": times, "OP": op, "PV": [1.0] * len(op)})


def _write(at_s: float, old: float, new: float) -> list[object]:
    t = T0 + timedelta(seconds=at_s)
    return [IntentEvent("OP", new, old, t, True), WrittenEvent("OP", new, new, t)]


def test_writes_inside_an_interval_are_held_as_their_mean_and_on_the_scan_as_they_are() -> None:
    """A move at a scan instant leaves its row as it is; two writes 2 s and 4 s into a
    6 s interval give that row the mean in force over it (50 for 2 s, 52 for 2 s, 54
    for 2 s: 52); the rows after are as recorded; the data given are not changed."""
    df = _data([50.0, 50.0, 50.0, 54.0])
    events = _write(6.0, 48.0, 50.0) + _write(14.0, 50.0, 52.0) + _write(16.0, 52.0, 54.0)
    out = held_over(df, events, ["OP"], SCAN_S)
    assert list(out["OP"]) == pytest.approx([50.0, 50.0, 52.0, 54.0])
    assert list(df["OP"]) == [50.0, 50.0, 50.0, 54.0]
    assert list(out["PV"]) == [1.0] * 4


def test_a_record_with_every_write_on_the_scan_is_the_data_as_they_are() -> None:
    """No write inside an interval, or one whose outcome is not known: the same frame."""
    df = _data([50.0, 54.0, 54.0])
    unknown = [
        IntentEvent("OP", 50.0, 54.0, T0 + timedelta(seconds=9), True),
        UnconfirmedEvent("OP", 50.0, 54.0, float("nan"), "no reply", T0),
    ]
    assert held_over(df, _write(6.0, 50.0, 54.0) + unknown, ["OP"], SCAN_S) is df
    assert held_over(df, [], ["OP", "FI-102.PV"], SCAN_S) is df
