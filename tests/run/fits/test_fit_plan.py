"""fit_plan on records made here: what it leaves out, and that one CV does not cost another."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from agent.identify.models import ProcessModel
from agent.plan import Plan, parse_plan
from agent.run.fits.fitting import fit_plan
from agent.run.fits.online import judge

ROOT = Path(__file__).resolve().parents[3]
TRUE = ProcessModel("fopdt", 0.8, 22.7, 45.0)


def _plan() -> object:
    data = yaml.safe_load((ROOT / "config" / "plans" / "pure_deadtime_open_loop.yaml").read_text())
    data["server"]["username"] = None
    data["server"] |= {"policy": "None", "mode": "None"}
    data["cvs"].append({"tag": "TI-2.PV", "low": 0.0, "high": 100.0})
    data["dvs"] = ["FI-9.PV"]
    return parse_plan(data)


def test_a_cv_that_cannot_be_fitted_is_named_and_the_others_are_fitted() -> None:
    """TI-2.PV bad throughout: TIC-601.PV's model is there all the same, and
    ``run.not_fitted`` names TI-2.PV with why. A DV that moved only inside a stretch too
    short to be a segment is not fitted as an input."""
    rng = np.random.default_rng(0)
    n = 600
    op = 50.0 + np.r_[np.zeros(50), np.repeat(rng.choice([-3.0, 3.0], n // 15), 15)][:n]
    pv = 60.0 + TRUE.simulate(op - 50.0, 3.0) + 0.05 * rng.standard_normal(n)
    dv = 5.0 + 0.01 * rng.standard_normal(n)
    dv[293:308] += 4.0  # its only move (beyond its noise: a DV that moved) ...
    op[[290, 310]] = np.nan  # ... inside a stretch of 19 good inputs
    df = pd.DataFrame(
        {
            "time": pd.date_range("2026-01-05T06:00:00Z", periods=n, freq="3s"),
            "TIC-601.OP": op,
            "TIC-601.PV": pv,
            "TI-2.PV": np.full(n, np.nan),
            "FI-9.PV": dv,
        }
    )
    fitted = fit_plan(_plan(), df, {}, "fopdt", source="test", run={"id": "t"})  # type: ignore[arg-type]
    run = fitted.doc["run"]
    assert [m["pv"] for m in fitted.doc["models"]] == ["TIC-601.PV"]
    assert run["not_fitted"][0]["pv"] == "TI-2.PV"
    assert run["dvs"] == []
    (m,) = fitted.doc["models"]
    assert abs(m["deadtime_s"] - TRUE.deadtime_s) < 0.5


def test_no_model_has_the_same_tag_as_pv_and_input() -> None:
    """A plan that lists the OP of a loop kept in AUTO as a DV (refused by plan validation
    now; a plan made before, or bypassing it) never yields ``PIC-7.OP against PIC-7.OP``:
    the OP, fitted as the output an MPC needs of the loop, is not its own input."""
    plan = _plan()
    assert isinstance(plan, Plan)
    plan = plan.model_copy(
        update={
            "cvs": [*plan.cvs, plan.cvs[0].model_copy(update={"tag": "PIC-7.PV"})],
            "dvs": ["PIC-7.OP"],
            "required_modes": {**plan.required_modes, "PIC-7": "AUTO"},
        }
    )
    rng = np.random.default_rng(1)
    n = 600
    op = 50.0 + np.r_[np.zeros(50), np.repeat(rng.choice([-3.0, 3.0], n // 15), 15)][:n]
    pv = 60.0 + TRUE.simulate(op - 50.0, 3.0) + 0.05 * rng.standard_normal(n)
    pic_op = 40.0 + ProcessModel("fopdt", -1.5, 9.0, 30.0).simulate(op - 50.0, 3.0)
    df = pd.DataFrame(
        {
            "time": pd.date_range("2026-01-05T06:00:00Z", periods=n, freq="3s"),
            "TIC-601.OP": op,
            "TIC-601.PV": pv,
            "PIC-7.PV": 7.0 + 0.01 * rng.standard_normal(n),
            "PIC-7.OP": pic_op + 0.05 * rng.standard_normal(n),
        }
    )
    fitted = fit_plan(plan, df, {}, "fopdt", source="test", run={"id": "t"})
    pairs = [(m["pv"], m["mv"]) for m in fitted.doc["models"]]
    assert all(pv != mv for pv, mv in pairs), pairs
    assert ("PIC-7.OP", "TIC-601.OP") in pairs
    (own,) = [m for m in fitted.doc["models"] if m["pv"] == "PIC-7.OP"]
    assert own["gain"] == pytest.approx(-1.5, rel=0.05)


#: The DV's true path into TIC-601.PV: deadtime 30 s, on a 3 s scan.
DV_PATH = ProcessModel("fopdt", -0.5, 30.0, 40.0)


def _sampled_dv_records(seed: int) -> pd.DataFrame:
    """TIC-601 driven by its OP (written: held over each scan) and by a DV that steps at
    instants between the scans (sampled at each scan), simulated on a grid 12 times
    finer than the 3 s scan."""
    fine, scans = 12, 900
    rng = np.random.default_rng(seed)
    op = 50.0 + np.r_[np.zeros(40), np.repeat(rng.choice([-3.0, 3.0], scans // 20), 20)][:scans]
    dv = np.zeros(scans * fine)
    for at in np.sort(rng.choice(np.arange(60 * fine, scans * fine), 16, replace=False)):
        dv[at:] += rng.choice([-1.0, 1.0]) * 8.0 * (1.0 + rng.random())  # off the scan grid
    dt = 3.0 / fine
    pv_fine = TRUE.simulate(np.repeat(op - 50.0, fine), dt) + DV_PATH.simulate(dv, dt)
    return pd.DataFrame(
        {
            "time": pd.date_range("2026-01-05T06:00:00Z", periods=scans, freq="3s"),
            "TIC-601.OP": op,
            "TIC-601.PV": 60.0 + pv_fine[::fine] + 0.02 * rng.standard_normal(scans),
            "FI-9.PV": 5.0 + dv[::fine] + 0.02 * rng.standard_normal(scans),
        }
    )


def test_a_sampled_dv_is_not_taken_as_held_so_its_deadtime_is_unbiased() -> None:
    """A DV is measured at the scan, not held over it: its changes fall between samples,
    and a zero-order hold puts each up to a scan late (the deadtime half a scan short on
    average). Aligned as sampled, the DV's deadtime over seeds is within a quarter scan
    of the truth, and each seed's within the half scan a change's unknown instant
    allows; the MV's (held: written) is unchanged by it."""
    plan = _plan()
    assert isinstance(plan, Plan)
    plan = plan.model_copy(update={"cvs": plan.cvs[:1]})
    errors = []
    for seed in range(6):
        fitted = fit_plan(plan, _sampled_dv_records(seed), {}, "fopdt", source="t", run={})
        models = {m["mv"]: m for m in fitted.doc["models"]}
        assert models["FI-9.PV"]["input"] == "dv"
        errors.append(models["FI-9.PV"]["deadtime_s"] - DV_PATH.deadtime_s)
        assert abs(models["TIC-601.OP"]["deadtime_s"] - TRUE.deadtime_s) < 0.25 * plan.scan_s
    assert max(abs(e) for e in errors) < 0.5 * plan.scan_s, errors
    assert abs(float(np.mean(errors))) < 0.25 * plan.scan_s, errors


def test_a_test_in_which_only_a_dv_moved_has_nothing_to_fit_yet() -> None:
    """A test is about its MVs: early in one, before its first move, the feed stepping
    is no fit (history's DV-only episodes are fitted, a test's records never), and the
    online refit says there is nothing to fit yet rather than ending the test on the
    DV's model."""
    plan = _plan()
    assert isinstance(plan, Plan)
    records = _sampled_dv_records(0)
    records["TIC-601.OP"] = 50.0  # not moved yet
    data = records.to_csv(index=False).encode()
    end = records["time"].iloc[-1].to_pydatetime()
    refit = judge(plan, data, {}, end, planned_s=3600.0, periods_s={})
    assert refit.fitted is None
    assert "no MV moved" in refit.verdict.reason
    assert not refit.verdict.sufficient
