"""The recorder: value, status and time per scan, flushed per row, gaps and bad marked."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from agent.cli import main
from agent.dcs.client import Reading
from agent.identify import ProcessModel
from agent.run.recorder import Recorder

from ..identify.signals import prbs

T0 = datetime(2026, 1, 5, 6, 0, tzinfo=UTC)


def good(v: float, t: datetime) -> Reading:
    return Reading(v, "Good", True, t)


def test_rows_survive_a_crash_and_mark_bad_and_gaps(tmp_path: Path) -> None:
    """Without close() every row is on disk; bad values are empty with their status."""
    path = tmp_path / "run" / "data.csv"
    rec = Recorder(path, ["TIC-101.PV", "TIC-101.OP"])
    rec.record(T0, {"TIC-101.PV": good(350.0, T0), "TIC-101.OP": good(50.0, T0)})
    t1 = T0 + timedelta(seconds=6)
    rec.record(
        t1,
        {
            "TIC-101.PV": Reading(math.nan, "BadSensorFailure", False, t1),
            "TIC-101.OP": good(50.0, t1),
        },
    )
    rec.gap(T0 + timedelta(seconds=12), "connection lost")
    # No close(): as if the process died here.
    df = Recorder.read(path)
    assert len(df) == 3
    assert df["TIC-101.PV"].iloc[0] == 350.0
    assert np.isnan(df["TIC-101.PV"].iloc[1])
    assert df["TIC-101.PV.status"].iloc[1] == "BadSensorFailure"
    assert df["TIC-101.OP.status"].iloc[2] == "Gap: connection lost"
    assert df["time"].iloc[2] == T0 + timedelta(seconds=12)
    assert df["TIC-101.PV.source_time"].iloc[1] == t1.isoformat()
    assert df["TIC-101.PV.source_time"].isna().iloc[2]  # a gap has no source time
    rec.close()
    again = Recorder(path, ["TIC-101.PV", "TIC-101.OP"])  # reopened after a restart
    again.record(T0 + timedelta(seconds=18), {})
    again.close()
    assert len(Recorder.read(path)) == 4


def test_a_recorded_run_fits_with_stepagent_fit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The data file is what `stepagent fit` reads: time column, MV and PV columns."""
    true = ProcessModel("fopdt", 2.0, 60.0, 90.0)
    u = 50.0 + prbs(800, 6, 4.0)
    y = 350.0 + true.simulate(u - 50.0, 6.0)
    path = tmp_path / "data.csv"
    rec = Recorder(path, ["TIC-101.OP", "TIC-101.PV"])
    for k in range(800):
        t = T0 + timedelta(seconds=6 * k)
        rec.record(t, {"TIC-101.OP": good(float(u[k]), t), "TIC-101.PV": good(float(y[k]), t)})
    rec.close()
    args = ["fit", str(path), "--mv", "TIC-101.OP", "--pv", "TIC-101.PV", "--time-col", "time"]
    assert main([*args, "--model", "fopdt", "--json"]) == 0
    model = json.loads(capsys.readouterr().out)["models"][0]
    assert model["gain"] == pytest.approx(2.0, rel=1e-6)
    assert model["deadtime_s"] == pytest.approx(60.0, rel=1e-6)
