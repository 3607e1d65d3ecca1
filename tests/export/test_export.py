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


def _read_steps(path: Path) -> tuple[dict[str, dict[str, str]], dict[str, list[float]]]:
    """The header block (key -> column -> value) and the columns of a step_responses.csv."""
    with path.open() as fh:
        rows = list(csv.reader(fh))
    tags = rows[0][1:]
    keyed = [r for r in rows[1:] if not r[0][:1].isdigit()]
    body = [r for r in rows[1:] if r[0][:1].isdigit()]
    head = {r[0]: dict(zip(tags, r[1:], strict=True)) for r in keyed}
    cols = {t: [float(r[i + 1]) for r in body] for i, t in enumerate(tags)}
    cols["time_s"] = [float(r[0]) for r in body]
    return head, cols


def test_step_response_csv_settles_at_the_gain(tmp_path: Path) -> None:
    """The unit-step column is zero through the deadtime and ends at the gain exactly."""
    true, result = _fit()
    path = write_step_responses(tmp_path / "s.csv", [result], TS)
    head, cols = _read_steps(path)
    assert head["role"]["TIC-101.PV/TIC-101.OP"] == ""  # fits do not say MV or DV
    assert head["grade"]["TIC-101.PV/TIC-101.OP"] == result.paths[0].grade
    col = cols["TIC-101.PV/TIC-101.OP"]
    assert cols["time_s"][0] == TS
    assert col[: int(true.deadtime_s // TS) - 1] == pytest.approx([0.0] * 9, abs=1e-9)
    assert col[-1] == result.paths[0].model.gain


def test_step_response_csv_follows_the_matrix_rules(tmp_path: Path) -> None:
    """Columns of one length (held at the gain, never blank), units, grade and role in the
    header, a curve graded D or "-" zeroed."""
    _true, result = _fit()
    doc = models_document({"scan_s": TS}, [result])
    (m,) = doc["models"]
    m |= {"units": {"pv": "°C", "mv": "%"}, "input": "mv"}
    fast = m | {"pv": "TIC-102.PV", "lag_s": 10.0, "deadtime_s": 6.0, "grade": "B"}
    dip = m | {"pv": "AIC-103.PV", "gain": -0.056, "grade": "-", "units": {"pv": "%"}}
    ff = m | {"pv": "TIC-101.PV", "mv": "FEED", "grade": "C", "input": "dv"}
    doc["models"] += [fast, dip, ff]
    head, cols = _read_steps(write_step_responses(tmp_path / "s.csv", doc, TS))
    assert len({len(c) for c in cols.values()}) == 1
    assert cols["TIC-102.PV/TIC-101.OP"][-1] == fast["gain"]
    assert head["grade"]["TIC-101.PV/TIC-101.OP"] == m["grade"]
    assert head["cv_units"]["TIC-101.PV/TIC-101.OP"] == "°C"
    assert head["role"]["TIC-101.PV/FEED"] == "dv"
    assert head["include"]["AIC-103.PV/TIC-101.OP"] == "0"
    assert head["reason"]["AIC-103.PV/TIC-101.OP"] == "ungraded (-)"
    assert set(cols["AIC-103.PV/TIC-101.OP"]) == {0.0}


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
