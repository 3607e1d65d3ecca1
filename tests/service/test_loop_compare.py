"""A closed-loop model beside the open-loop model of its pair (issue 27, item 11's last
clause): the open-loop deadtime 274.3 s outside the closed-loop FOPDT's [257.5, 265.7] s
is said, in the catalog's entry; intervals that hold the open-loop values say nothing
missed; an open-loop model, another instance's, or a pair without an open-loop model get
no comparison."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

from agent.service.catalog import catalog_entries
from agent.service.loop_compare import kind_of_test, open_loop_checks
from agent.service.schema import ModelRow

T0 = datetime(2026, 1, 5, 7, tzinfo=UTC)


def _model(
    n: int,
    mode: str,
    *,
    kind: str = "fopdt",
    gain: float = 2.0,
    deadtime_s: float = 274.3,
    lag_s: float = 180.0,
    ci95: dict[str, list[float]] | None = None,
    instance: str = "unit-a",
) -> ModelRow:
    doc: dict[str, Any] = {"pv": "TIC-101.PV", "mv": "TIC-101.OP", "type": kind}
    doc["ci95"] = ci95 or {}
    return ModelRow(
        id=n,
        run_id=f"run{n}",
        instance=instance,
        pv="TIC-101.PV",
        mv="TIC-101.OP",
        type=kind,
        gain=gain,
        deadtime_s=deadtime_s,
        lag_s=lag_s,
        grade="A",
        conditions={"TIC-101": mode, "AIC-103": "AUTO"},
        doc=doc,
        created_at=T0 + timedelta(hours=n),
    )


OPEN = _model(1, "MAN", kind="sopdt", gain=1.6, deadtime_s=274.3, lag_s=150.0)
CLOSED = _model(
    2,
    "AUTO",
    gain=1.62,
    deadtime_s=261.6,
    lag_s=200.0,
    ci95={"gain": [1.55, 1.70], "deadtime_s": [257.5, 265.7], "lag_s": [190.0, 210.0]},
)


def test_a_closed_loop_interval_that_misses_the_open_loop_model_is_said() -> None:
    """The deadtime's interval misses 274.3 s; the gain's holds 1.6; the lag is not
    compared across structures (SOPDT against FOPDT)."""
    got = open_loop_checks([OPEN, CLOSED])
    assert list(got) == [2]
    assert got[2] == {
        "model_id": 1,
        "misses": ["deadtime_s 261.6 s [257.5, 265.7] misses the open loop's 274.3 s"],
    }


def test_intervals_holding_the_open_loop_values_miss_nothing() -> None:
    wide = _model(3, "AUTO", ci95={"gain": [1.0, 3.0], "deadtime_s": [250.0, 290.0]})
    assert open_loop_checks([OPEN, wide])[3] == {"model_id": 1, "misses": []}


def test_the_lag_is_compared_within_one_structure() -> None:
    opened = _model(4, "MAN", lag_s=150.0)
    got = open_loop_checks([opened, CLOSED])
    assert "lag_s 200 s [190, 210] misses the open loop's 150 s" in got[2]["misses"]


def test_no_comparison_without_an_open_loop_model_of_the_pair() -> None:
    elsewhere = _model(5, "MAN", instance="unit-b")
    assert open_loop_checks([elsewhere, CLOSED]) == {}
    assert open_loop_checks([CLOSED]) == {}


def test_the_test_kind_is_the_models_own_word_before_the_mode() -> None:
    said = _model(6, "AUTO")
    said.doc = {**said.doc, "test": "open-loop"}
    assert kind_of_test(said) == "open-loop"
    said.doc = {**said.doc, "test": "closed"}
    assert kind_of_test(said) == "closed-loop"
    assert kind_of_test(_model(7, "CAS")) == "closed-loop"
    assert kind_of_test(_model(8, "IMAN")) is None


def test_catalog_entries_carry_the_approval_fields() -> None:
    """Each entry says whether it is approved and current, by whom and when."""
    (entry,) = catalog_entries([OPEN])
    assert (entry["approved"], entry["current"]) == (False, False)
    assert (entry["approved_by"], entry["approved_at"]) == (None, None)
