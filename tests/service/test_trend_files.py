"""A run's trend read from its files: a run with no data yet is no rows; a row being
written when the trend is read is not read half."""

from __future__ import annotations

import json
import os
from pathlib import Path

import agent.service.trend as trend
from agent.plan import load_plan

from .harness import PLAN, ROOT


def _files(run_dir: Path) -> trend.TrendFiles:
    names = ("data.csv", "journal.jsonl", "plan.json", "tags.json")
    return trend.TrendFiles(
        *(os.open(run_dir / n, os.O_RDONLY) if (run_dir / n).exists() else None for n in names)
    )


def test_a_run_with_no_data_yet_and_a_row_being_written(tmp_path: Path) -> None:
    """A run directory with its plan and no data.csv: no rows, each series with no
    values. A data.csv whose last row is being written: that row is not read half."""
    plan = load_plan(ROOT / "config" / "plans" / f"{PLAN}.yaml")
    (tmp_path / "plan.json").write_text(json.dumps(plan.model_dump(mode="json")))
    empty = trend.read_trend(_files(tmp_path), 800)
    assert (empty["rows"], empty["start"], empty["t_s"]) == (0, None, [])
    assert {s["tag"] for s in empty["series"]} >= {"TIC-101.OP", "TIC-101.PV"}
    assert all(s["values"] == [] for s in empty["series"])
    (tmp_path / "data.csv").write_text(
        "time,phase,TIC-101.OP\n"
        "2026-01-05T07:00:00+00:00,baseline,50.0\n"
        "2026-01-05T07:00:06+00:00,baseline,50.0\n"
        "2026-01-05T07:00:12+00:00,bas"
    )
    got = trend.read_trend(_files(tmp_path), 800)
    assert (got["rows"], got["t_s"], got["end"]) == (2, [0.0, 6.0], "2026-01-05T07:00:06+00:00")
    op = next(s for s in got["series"] if s["tag"] == "TIC-101.OP")
    assert op["values"] == [50.0, 50.0]


def test_a_closed_loop_tests_sp_and_pv_are_on_one_chart() -> None:
    """The closed-loop plan: its SP (the MV, with the approved range) and its loop's PV
    (with the CV's limits) share the loop's chart; the OP the controller moved has its
    own; the DV its own."""
    plan = load_plan(ROOT / "config" / "plans" / "heater_tic101_closed_loop.yaml")
    got = {s.tag: s for s in trend.trend_series(plan)}
    sp, pv, op = got["TIC-101.SP"], got["TIC-101.PV"], got["TIC-101.OP"]
    assert (sp.role, sp.chart, sp.low, sp.high) == ("SP", "TIC-101", 340.0, 360.0)
    assert (pv.role, pv.chart, pv.low, pv.high) == ("PV", "TIC-101", 320.0, 380.0)
    assert (op.role, op.chart) == ("OP", "TIC-101.OP")
    assert got["FI-102.PV"].role == "DV"
    assert list(got) == ["TIC-101.SP", "TIC-101.PV", "TIC-101.OP", "FI-102.PV"]
