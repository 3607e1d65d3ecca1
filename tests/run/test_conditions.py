"""What a run's models hold for (issue 27 item 6): the test's kind, the modes of the other
loops and the tuning (KC, TI, TD) of those kept in AUTO, read at the start of the test and
checked at its end — a change said on the models, a DCS without tuning nodes said so."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from agent.history.window import fit_history
from agent.plan import Plan, parse_plan
from agent.records import TimeSlice
from agent.run import RunState
from agent.service.catalog import conditions
from agent.sim import Plant
from agent.sim.plantfile import parse_plant

from .harness import ROOT, Rig, rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

TUNING = {"KC": 0.5, "TI": 10.0, "TD": 0.0}


def _plant() -> Plant:
    """The pure-deadtime rig with a coolant flow loop, FIC-602, in AUTO beside TIC-601."""
    data = yaml.safe_load((ROOT / "config" / "plants" / "pure_deadtime.yaml").read_text())
    data.pop("true_models")
    data["signals"].append(
        {
            "name": "coolant_flow",
            "base": 5.0,
            "paths": [{"from": "FIC-602.valve", "elements": [{"gain": 0.1}, {"lag_s": 3.0}]}],
        }
    )
    data["loops"].append(
        {
            "tag": "FIC-602",
            "description": "Coolant flow",
            "pv": {"signal": "coolant_flow", "range": [0.0, 10.0], "units": "m3/h"},
            "op": {"initial": 50.0, "valve": {}},
            "tuning": {"kc": TUNING["KC"], "ti_s": TUNING["TI"]},
            "action": "reverse",
            "mode": "AUTO",
        }
    )
    plant = Plant(parse_plant(data, "pure deadtime with a coolant loop"))
    plant.advance(600.0)
    return plant


def _plan(r: Rig) -> Plan:
    data: dict[str, Any] = yaml.safe_load(
        (ROOT / "config" / "plans" / "pure_deadtime_open_loop.yaml").read_text()
    )
    data["required_modes"] = {"TIC-601": "MAN", "FIC-602": "AUTO"}
    data["max_duration_s"] = 1800.0
    data["server"] = r.plan("pure_deadtime_open_loop.yaml").server.model_dump(mode="json")
    return parse_plan(data, "TIC-601 open loop, FIC-602 in AUTO")


def _model(out_dir: Path) -> dict[str, Any]:
    doc = json.loads((out_dir / "models.json").read_text())
    model: dict[str, Any] = next(m for m in doc["models"] if m["pv"] == "TIC-601.PV")
    return model


async def test_a_model_holds_for_the_other_loops_modes_and_tuning(tmp_path: Path) -> None:
    """The model says its test is open loop, FIC-602's mode and its KC/TI/TD as read,
    nothing changed; the catalog compares and filters on the same."""
    async with asyncio.timeout(120), rig(_plant()) as r:
        plan = _plan(r)
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    m = _model(out.run_dir.path)
    assert m["test"] == "open-loop"
    assert m["conditions"] == {"FIC-602": "AUTO"}  # not TIC-601's own MAN: that is `test`
    assert m["tuning"] == {"FIC-602": TUNING}
    assert not [w for w in m["warnings"] if w["code"].startswith("tuning")]
    held = json.loads((out.run_dir.path / "conditions.json").read_text())
    assert held["start"]["loops"] == held["end"]["loops"] == {"FIC-602": TUNING}
    assert conditions(m, plan) == {
        "FIC-602": "AUTO",
        "FIC-602.KC": "0.5",
        "FIC-602.TI": "10",
        "FIC-602.TD": "0",
    }


async def test_tuning_changed_mid_test_is_a_warning_saying_from_what_to_what(
    tmp_path: Path,
) -> None:
    """The operator retunes FIC-602 during the test: the run completes, and the model
    warns ``tuning-changed`` naming the parameter, its value at the start and at the end."""
    plant = _plant()
    async with asyncio.timeout(120), rig(plant) as r:
        plan = _plan(r)

        async def retune() -> None:
            r.plant.write("FIC-602.KC", 0.8)

        r.at(plant.t_s + 900.0, retune)
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    m = _model(out.run_dir.path)
    (w,) = [w for w in m["warnings"] if w["code"] == "tuning-changed"]
    assert "FIC-602's tuning changed during the test (KC 0.5 -> 0.8)" in w["message"]
    assert w["numbers"] == {"FIC-602.KC.start": 0.5, "FIC-602.KC.end": 0.8}
    assert m["tuning"] == {"FIC-602": TUNING}  # as at the start
    summary = (out.run_dir.path / "summary.txt").read_text()
    assert "tuning-changed: FIC-602's tuning changed" in summary


async def test_a_dcs_without_tuning_nodes_says_not_exposed_and_the_run_completes(
    tmp_path: Path,
) -> None:
    """A server that has no KC, TI or TD node for FIC-602: each reads "not exposed", the
    run is DONE, and nothing is said to have changed."""
    omit = {f"FIC-602.{p}" for p in TUNING}
    async with asyncio.timeout(120), rig(_plant(), omit=omit) as r:
        out = await r.execute(_plan(r), tmp_path)
    assert out.state is RunState.DONE, out.reason
    m = _model(out.run_dir.path)
    assert m["tuning"] == {"FIC-602": dict.fromkeys(TUNING, "not exposed")}
    assert not [w for w in m["warnings"] if w["code"].startswith("tuning")]


async def test_a_history_fit_says_the_tuning_it_read_and_that_it_was_not_checked(
    tmp_path: Path,
) -> None:
    """``fit --history``: the tuning is read at the fit, not over the window, and each
    model says so (``tuning-unchecked``) beside the values it read."""
    plant = _plant()
    start = plant.now
    rng = np.random.default_rng(7)
    for _ in range(240):  # the operator moving TIC-601's OP, as a test would
        plant.write("TIC-601.OP", 50.0 + 3.0 * float(rng.choice([-1.0, 1.0])))
        plant.advance(float(rng.choice([9.0, 30.0, 60.0])))
    async with asyncio.timeout(120), rig(plant) as r:
        doc = await fit_history(_plan(r), r.dcs, [TimeSlice(start, plant.now)], tmp_path / "fit")
    m = next(m for m in doc["models"] if m["pv"] == "TIC-601.PV")
    assert m["tuning"] == {"FIC-602": TUNING}
    assert doc["run"]["tuning"]["read"] == "at the fit, not over the window"
    (w,) = [w for w in m["warnings"] if w["code"] == "tuning-unchecked"]
    assert "the tuning of FIC-602 was read at the fit, not over the window" in w["message"]
