"""Exports: models.json, step-response CSV, python-control transfer functions."""

from __future__ import annotations

import csv
from pathlib import Path

import control
import numpy as np
import pytest

from agent.export import SCHEMA, models_document, write_step_responses
from agent.export.control import transfer_functions
from agent.identify import FitResult, ProcessModel, fit

from ..identify.signals import prbs

TS = 6.0


def _fit() -> tuple[ProcessModel, FitResult]:
    true = ProcessModel("fopdt", 2.0, 60.0, 90.0)
    u = prbs(600, 8, 1.0, nbits=7)
    y = 350.0 + true.simulate(u, TS)
    return true, fit(y, {"TIC-101.OP": 50.0 + u}, TS, model="fopdt", pv="TIC-101.PV")


def test_models_document_carries_the_schema_and_every_path() -> None:
    """One entry per path with the fields MPC tools read."""
    _true, result = _fit()
    doc = models_document({"id": "r1", "plan": "p"}, [result])
    assert doc["schema"] == SCHEMA == "stepagent.models/2"
    assert doc["run"] == {"id": "r1", "plan": "p"}
    (m,) = doc["models"]
    for key in ("pv", "mv", "type", "gain", "gain_fraction", "deadtime_s", "lag_s", "ci95"):
        assert key in m
    assert m["grade"] in "ABCD"
    assert isinstance(m["warnings"], list)


def test_step_response_csv_settles_at_the_gain(tmp_path: Path) -> None:
    """The unit-step column starts at zero through the deadtime and ends at the gain."""
    true, result = _fit()
    path = write_step_responses(tmp_path / "s.csv", [result], TS)
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    col = [float(r["TIC-101.PV/TIC-101.OP"]) for r in rows]
    assert float(rows[0]["time_s"]) == TS
    assert col[: int(true.deadtime_s // TS) - 1] == pytest.approx([0.0] * 9, abs=1e-9)
    assert col[-1] == pytest.approx(2.0, rel=0.01)


def test_transfer_functions_match_the_models() -> None:
    """FOPDT: DC gain K and pole at -1/τ; integrating: a pole at 0; deadtime beside."""
    doc = {
        "models": [
            {"pv": "A", "mv": "B", "type": "fopdt", "gain": 2.0, "deadtime_s": 60.0, "lag_s": 90.0},
            {"pv": "L", "mv": "F", "type": "integrating", "gain": -0.008, "deadtime_s": 30.0,
             "lag_s": 0.0},
        ]
    }  # fmt: skip
    fo, integ = transfer_functions(doc, pade_order=3)
    assert float(np.real(control.dcgain(fo.tf))) == pytest.approx(2.0)
    assert np.real(control.poles(fo.tf)) == pytest.approx([-1.0 / 90.0])
    assert fo.deadtime_s == 60.0
    assert float(np.real(control.dcgain(fo.with_delay))) == pytest.approx(2.0)
    assert np.abs(control.poles(integ.tf)).min() == pytest.approx(0.0, abs=1e-12)
    assert integ.with_delay is not None
