"""The catalog's drift compares like models only: the same pair, instance, structure and
conditions. Each case the issue saw compared unlike models — the O2 trim MAN against
AUTO (gain ratio 0.799), unit B's model against unit A's (1.249), a second order against
an FOPDT (a −20 s lag change) — and now says what differs instead; a like model further
back is the one drift is from. The API filters by instance and conditions."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

from agent.service.catalog import catalog_entries
from agent.service.schema import ModelRow

T0 = datetime(2026, 1, 5, 7, tzinfo=UTC)
HEATER = {"TIC-101": "MAN", "AIC-103": "AUTO"}


def _model(
    n: int,
    *,
    gain: float = 2.0,
    lag_s: float = 180.0,
    instance: str = "unit-a",
    kind: str = "fopdt",
    conditions: dict[str, str] | None = None,
) -> ModelRow:
    held = dict(HEATER if conditions is None else conditions)
    doc: dict[str, Any] = {"pv": "TIC-101.PV", "mv": "TIC-101.OP", "type": kind, "gain": gain}
    return ModelRow(
        id=n,
        run_id=f"run{n}",
        instance=instance,
        pv="TIC-101.PV",
        mv="TIC-101.OP",
        type=kind,
        gain=gain,
        deadtime_s=267.0,
        lag_s=lag_s,
        grade="A",
        conditions=held,
        doc=doc,
        created_at=T0 + timedelta(hours=n),
    )


def _by_id(rows: list[ModelRow], **filters: Any) -> dict[int, dict[str, Any]]:
    return {e["id"]: e for e in catalog_entries(rows, **filters)}


def test_a_like_model_drifts_from_the_one_before() -> None:
    got = _by_id([_model(1), _model(2, gain=2.2, lag_s=200.0)])
    assert got[1]["drift"] is None
    assert got[1]["unlike_previous"] is None
    drift = got[2]["drift"]
    assert drift["previous_id"] == 1
    assert drift["gain_ratio"] == 2.2 / 2.0
    assert drift["lag_change_s"] == 20.0
    assert got[2]["unlike_previous"] is None


def test_a_change_of_conditions_is_said_not_read_as_drift() -> None:
    """The O2 trim MAN then AUTO: no gain ratio, the mode change named."""
    got = _by_id([_model(1, conditions={**HEATER, "AIC-103": "MAN"}), _model(2, gain=1.6)])
    assert got[2]["drift"] is None
    assert got[2]["unlike_previous"] == {
        "previous_id": 1,
        "differs": ["conditions AIC-103 MAN -> AUTO"],
    }


def test_another_instance_and_another_structure_are_not_compared() -> None:
    got = _by_id(
        [_model(1), _model(2, gain=2.5, instance="unit-b"), _model(3, kind="sopdt", lag_s=160)]
    )
    assert got[2]["drift"] is None
    assert got[2]["unlike_previous"]["differs"] == ["instance unit-a -> unit-b"]
    assert got[3]["drift"] is None
    assert got[3]["unlike_previous"]["differs"] == [
        "instance unit-b -> unit-a",
        "structure fopdt -> sopdt",
    ]


def test_drift_is_from_the_newest_like_model_further_back() -> None:
    """A, then B's model, then A again: A's second model drifts from its first."""
    got = _by_id([_model(1), _model(2, instance="unit-b"), _model(3, gain=1.8)])
    assert got[3]["drift"]["previous_id"] == 1
    assert got[3]["drift"]["gain_ratio"] == 0.9
    assert got[3]["unlike_previous"]["differs"] == ["instance unit-b -> unit-a"]


def test_the_catalog_filters_by_instance_and_conditions() -> None:
    rows = [
        _model(1),
        _model(2, instance="unit-b"),
        _model(3, conditions={**HEATER, "AIC-103": "MAN"}),
    ]
    assert list(_by_id(rows, instance="unit-b")) == [2]
    assert sorted(_by_id(rows, conditions={"AIC-103": "MAN"})) == [3]
    assert sorted(_by_id(rows, instance="unit-a", conditions={"TIC-101": "MAN"})) == [1, 3]
    # Filtering keeps each entry's drift as the whole catalog has it.
    assert _by_id(rows, conditions={"AIC-103": "MAN"})[3]["unlike_previous"]["previous_id"] == 2
