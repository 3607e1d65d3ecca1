"""What a model holds for, from the tuning read at a test's start and end: a change said
from what to what, a parameter not read again at the end said unchecked, a DV's model of
no test kind."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from agent.plan import load_plan
from agent.run.fits.conditions import with_conditions
from agent.run.record.conditions import RunConditions, TuningRead

from ..harness import PLANS

T0 = datetime(2026, 1, 5, 7, tzinfo=UTC)
AIC = {"KC": 0.5, "TI": 40.0, "TD": 0.0}
FIC = {"KC": 0.8, "TI": 5.0, "TD": 0.0}


def _models(held: RunConditions) -> list[dict[str, Any]]:
    plan = load_plan(PLANS / "heater_tic101_open_loop.yaml")
    doc = {
        "run": {"id": "r"},
        "models": [
            {"pv": "TIC-101.PV", "mv": "TIC-101.OP", "input": "mv", "warnings": []},
            {"pv": "TIC-101.PV", "mv": "FI-102.PV", "input": "dv", "warnings": []},
        ],
    }
    out, _ = with_conditions(doc, (), plan, held)
    models: list[dict[str, Any]] = out["models"]
    return models


def test_a_change_and_a_parameter_not_read_again_are_said() -> None:
    start = TuningRead(T0, {"FIC-101": FIC, "AIC-103": AIC})
    end = TuningRead(
        T0, {"FIC-101": {**FIC, "TI": "not read (BadTimeout)"}, "AIC-103": {**AIC, "TI": 60.0}}
    )
    mv, dv = _models(RunConditions(start, end))
    assert (mv["test"], dv["test"]) == ("open-loop", None)
    assert mv["conditions"] == {"FIC-101": "CAS", "AIC-103": "AUTO"}
    assert dv["conditions"] == {"TIC-101": "MAN", "FIC-101": "CAS", "AIC-103": "AUTO"}
    codes = {w["code"]: w for w in mv["warnings"]}
    assert (
        "AIC-103's tuning changed during the test (TI 40 -> 60)"
        in codes["tuning-changed"]["message"]
    )
    assert codes["tuning-changed"]["numbers"] == {"AIC-103.TI.start": 40.0, "AIC-103.TI.end": 60.0}
    assert "FIC-101.TI not read again at the end" in codes["tuning-unchecked"]["message"]


def test_a_run_recorded_before_the_tuning_was_says_so_without_a_warning() -> None:
    mv, _ = _models(RunConditions(None, None, "not read"))
    assert mv["tuning"] == {"FIC-101": "not read", "AIC-103": "not read"}
    assert mv["warnings"] == []
