"""Test plans: the shipped ones load; bad ones get one clear message; design from a plan."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from agent.cli import main
from agent.errors import PlanError
from agent.plan import REFIT_BOUNDS_S, Plan, load_plan, parse_plan
from agent.signals.plan_design import design_plan

PLANS = Path(__file__).resolve().parents[2] / "config" / "plans"
SHIPPED = sorted(PLANS.glob("*.yaml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_plans_load_and_design(path: Path) -> None:
    """Every shipped plan validates and designs, each MV inside its envelope."""
    plan = load_plan(path)
    designs = design_plan(plan)
    assert [d.mv for d in designs] == [mv.node for mv in plan.mvs]
    for design, mv in zip(designs, plan.mvs, strict=True):
        assert design.schedule.duration_s <= plan.max_duration_s
        design.schedule.check(mv.envelope(plan.scan_s, plan.max_duration_s))


def base() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load((PLANS / "heater_tic101_open_loop.yaml").read_text())
    return data


CASES = [
    ("limits inverted", lambda d: d["mvs"][0].update(low=70.0), "mvs.0", "below high"),
    (
        "amplitude too big",
        lambda d: d["mvs"][0]["signal"].update(amplitude=11.0),
        "mvs.0",
        "cannot fit",
    ),
    ("hold below scan", lambda d: d["mvs"][0].update(min_hold_s=3.0), "", "below the scan"),
    (
        "closed loop writes OP",
        lambda d: d["mvs"][0].update(mode="AUTO"),
        "mvs.0",
        "must not write an OP",
    ),
    (
        "open loop writes SP",
        lambda d: d["mvs"][0].update(write="SP", mode="MAN"),
        "mvs.0",
        "in AUTO",
    ),
    ("unknown field", lambda d: d["mvs"][0].update(amplitud=3), "mvs.0.amplitud", "Extra inputs"),
    ("no prior for prbs", lambda d: d["mvs"][0].pop("prior"), "mvs.0", "give prior"),
    (
        "bad policy pair",
        lambda d: d.setdefault("server", {}).update(policy="None"),
        "server",
        "policy None",
    ),
    (
        "username in clear",
        lambda d: d["server"].update(policy="None", mode="None", username="operator"),
        "server.username",
        "in clear",
    ),
    (
        "default username in clear",
        lambda d: d["server"].update(policy="None", mode="None"),
        "server.username",
        "in clear",
    ),
    ("mode clash", lambda d: d["required_modes"].update({"TIC-101": "AUTO"}), "", "required_modes"),
    (
        "extension ends before the planned end",
        lambda d: d.update(stop_when={"gain_ci95_rel": 0.1, "max_duration_s": 3600.0}),
        "",
        "cannot end before the planned end",
    ),
    (
        "extension of a signal that is not repeated",
        lambda d: (
            d["mvs"][0]["signal"].update(kind="steps"),
            d.update(stop_when={"gain_ci95_rel": 0.1, "max_duration_s": 40000.0}),
        ),
        "",
        "only prbs and gbn are",
    ),
    (
        "stop rule's minimum longer than the test",
        lambda d: d.update(stop_when={"gain_ci95_rel": 0.1, "min_duration_s": 1e6}),
        "",
        "longer than the",
    ),
    (
        "refit faster than the scan",
        lambda d: d.update(stop_when={"gain_ci95_rel": 0.1, "refit_every_s": 1.0}),
        "",
        "below the scan",
    ),
    (
        "the OP of a loop kept in AUTO as a DV",
        lambda d: d["dvs"].append("AIC-103.OP"),
        "",
        "dvs.1: AIC-103.OP is the OP of AIC-103, kept in AUTO: a controller's OP is not an "
        "independent disturbance: it answers its own PV",
    ),
    (
        "the OP of a cascade primary as a DV",
        lambda d: (d["required_modes"].update({"PIC-7": "CAS"}), d["dvs"].append("PIC-7.OP")),
        "",
        "kept in CAS: a controller's OP is not an independent disturbance",
    ),
    (
        "the MV's own OP as a DV",
        lambda d: d["dvs"].append("TIC-101.OP"),
        "",
        "dvs.1: TIC-101.OP is the OP the test writes (mvs.0): an MV, not a DV",
    ),
    (
        "gain target of zero",
        lambda d: d.update(stop_when={"gain_ci95_rel": 0.0}),
        "stop_when.gain_ci95_rel",
        "greater than 0",
    ),
]


def test_the_op_of_a_loop_in_auto_is_refused_as_a_dv_in_a_closed_loop_test() -> None:
    """A closed-loop test keeps its MV's loop in AUTO: that OP is the model's input
    already, never a disturbance beside it."""
    data = yaml.safe_load((PLANS / "heater_tic101_closed_loop.yaml").read_text())
    data["dvs"].append("TIC-101.OP")
    with pytest.raises(PlanError, match="kept in AUTO: a controller's OP is not an independent"):
        parse_plan(data, "plan.yaml")


def test_the_op_of_a_loop_in_man_is_a_dv() -> None:
    """In MAN nothing answers the PV: the operator's OP is a disturbance like any other."""
    data = copy.deepcopy(base())
    data["required_modes"]["AIC-103"] = "MAN"
    data["dvs"].append("AIC-103.OP")
    assert parse_plan(data, "plan.yaml").dvs == ["FI-102.PV", "AIC-103.OP"]


def test_anonymous_on_the_none_policy_is_a_valid_plan() -> None:
    """Policy None with username None (the test harnesses' server) still validates."""
    data = copy.deepcopy(base())
    data["server"].update(policy="None", mode="None", username=None)
    assert parse_plan(data, "plan.yaml").server.username is None


@pytest.mark.parametrize(("name", "mutate", "field", "why"), CASES, ids=[c[0] for c in CASES])
def test_bad_plan_gets_one_clear_message(name: str, mutate: Any, field: str, why: str) -> None:
    """The error names the field and says why, on one line."""
    data = copy.deepcopy(base())
    mutate(data)
    with pytest.raises(PlanError) as info:
        parse_plan(data, "plan.yaml")
    assert info.value.field == field
    assert why in str(info.value)
    assert "\n" not in str(info.value)


def test_design_command_prints_and_draws(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`stepagent design` compares the kinds, marks the plan's, and draws the schedule."""
    png = tmp_path / "design.png"
    plan = str(PLANS / "heater_tic101_open_loop.yaml")
    assert main(["design", plan, "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "prbs    *" in out
    assert "gbn" in out
    assert "steps" in out
    assert png.stat().st_size > 1000
    assert main(["design", plan, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["mvs"][0]["report"]["kind"] == "prbs"
    assert data["mvs"][0]["report"]["gain_ci95_halfwidth"] > 0


def test_design_command_sizes_for_a_precision(capsys: pytest.CaptureFixture[str]) -> None:
    """Under each MV's table: the predicted intervals of each kind against the target, and
    the kind recommended with its reason; the JSON carries the same."""
    plan = str(PLANS / "heater_tic101_open_loop.yaml")
    assert main(["design", plan]) == 0
    out = capsys.readouterr().out
    assert "against the target (default): gain ±10 %, response ±25 %" in out
    header = next(line for line in out.splitlines() if "gain ±% end" in line)
    for column in ("after 1 h", "response ±%", "to target", "moves", "amplitude for target"):
        assert column in header
    below = out.splitlines()[out.splitlines().index(header) + 1 :][:3]
    rows = [line.split() for line in below]
    assert [r[0] for r in rows] == ["prbs", "gbn", "steps"]
    # ±4 % for 4.4 h: every kind is within the target after one settling time (16.5 min).
    assert all("16.5" in r for r in rows)
    (line,) = [line for line in out.splitlines() if line.startswith("  recommended ")]
    assert "reaches gain ±10 % and response ±25 % in 16.5 min" in line
    assert all(kind in line for kind in ("prbs", "gbn", "steps"))
    assert main(["design", plan, "--json"]) == 0
    (mv,) = json.loads(capsys.readouterr().out)["mvs"]
    assert line == f"  recommended {mv['recommendation']}"
    assert mv["recommended"] == line.split()[1].rstrip(":")
    prec = mv["report"]["precision"]
    assert prec["time_to_target_s"] == pytest.approx(270.0 + 4 * 180.0)
    assert 0.0 < prec["amplitude_for_target"] < prec["amplitude"] == 4.0
    assert mv["alternatives"]["gbn"]["precision"]["gain_ci95_rel"] > 0.0


def test_design_command_bad_plan_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A bad plan is one line on stderr and exit status 2."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nscan_s: 6\nmax_duration_s: 100\nmvs: []\n")
    assert main(["design", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "mvs" in err[0]


@pytest.mark.parametrize("kind", ["prbs", "gbn", "steps"])
def test_several_mvs_in_one_plan_are_designed_uncorrelated(kind: str) -> None:
    """Two MVs moved together: below 2/√N cross-correlation at the switching rate."""
    from agent.signals import correlation_bound

    data = base()
    second = copy.deepcopy(data["mvs"][0])
    second["tag"] = "AIC-103"
    data["mvs"].append(second)
    for mv in data["mvs"]:
        mv["signal"]["kind"] = kind
    data["required_modes"] = {"TIC-101": "MAN", "AIC-103": "MAN", "FIC-101": "CAS"}
    plan = parse_plan(data, "two.yaml")
    designs = design_plan(plan)
    dt = 60.0  # the plan's minimum hold
    n = min(len(d.schedule.sample(dt)) for d in designs)
    lags = round((270.0 + 4 * 180.0) / dt)
    assert correlation_bound([d.schedule for d in designs], dt, lags) < 2.0 / np.sqrt(n)


def test_design_says_when_a_stop_when_test_would_end_and_which_periods_end_it_sooner(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """The heater's PRBS with stop_when: the target is predicted well within the test,
    but one of its two periods (about 132 min) must pass first; more periods (at most
    6) would let it end sooner. Without stop_when nothing is said."""
    data = base()
    data["stop_when"] = {"gain_ci95_rel": 0.1, "min_duration_s": 1200.0}
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(data))
    (design,) = design_plan(load_plan(path))
    assert "with stop_when it would end after about 132 min" in design.early_end
    assert "signal.periods 6" in design.early_end
    assert main(["design", str(path)]) == 0
    assert "with stop_when it would end" in capsys.readouterr().out
    (plain,) = design_plan(load_plan(PLANS / "heater_tic101_open_loop.yaml"))
    assert plain.early_end == ""


def test_the_refit_interval_defaults_to_a_third_of_the_settling_time_within_bounds() -> None:
    """The rig (θ + 4τ of its prior 202 s, 3 s scan): every 66 s (67 s in whole scans);
    the heater (990 s): 5 min, the upper bound; a plan's own interval as it says."""
    rig = _load("pure_deadtime_open_loop.yaml", stop_when={"gain_ci95_rel": 0.1})
    assert rig.refit_interval_s() == 66.0
    heater = _load("heater_tic101_open_loop.yaml", stop_when={"gain_ci95_rel": 0.1})
    assert heater.refit_interval_s() == REFIT_BOUNDS_S[1]
    own = _load(
        "pure_deadtime_open_loop.yaml", stop_when={"gain_ci95_rel": 0.1, "refit_every_s": 100.0}
    )
    assert own.refit_interval_s() == 99.0


def _load(name: str, **changes: Any) -> Plan:
    data = yaml.safe_load((PLANS / name).read_text())
    data.update(changes)
    return parse_plan(data, name)
