"""The truth a FOPDT (or second-order) fit is checked against
(:mod:`agent.sim.equivalent`), and a plant recorded at the scan with its OPs' means over
each scan (:func:`record_scans`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from agent.errors import SimulationError
from agent.records import held_column
from agent.sim import Mode, Plant, load_plant_file, parse_plant
from agent.sim.equivalent import equivalent
from agent.sim.recording import record_scans

ROOT = Path(__file__).resolve().parents[2]


def test_a_plant_that_is_a_first_order_gives_its_own_model() -> None:
    """The pure-deadtime rig is a FOPDT and nothing else: its own gain, deadtime and lag
    (to its 0.5 s step), nothing left over."""
    spec = load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml")
    found = equivalent(spec, "TIC-601.PV", "TIC-601.OP", {"TIC-601": "MAN"}, step=5.0)
    m = found.model
    assert abs(m.gain - 0.8) < 1e-3
    assert abs(m.deadtime_s - 22.7) < 0.25
    assert abs(m.lag_s - 45.0) < 0.25
    assert found.misfit < 1e-3


def test_the_heater_under_its_o2_trim_is_no_first_order_and_gets_its_best_one() -> None:
    """TIC-101.OP through FIC-101's loop and AIC-103's O2 trim: its best FOPDT has the
    trim's steady gain (1.6 °C/%), a deadtime seconds longer than the fuel path's 267 s
    and a lag shorter than its 186 s, and leaves a misfit the path's own FOPDT would
    not; with AIC-103 in MAN, the path's gain (2 °C/%)."""
    spec = load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml")
    trimmed = equivalent(
        spec, "TIC-101.PV", "TIC-101.OP", {"TIC-101": "MAN", "AIC-103": "AUTO"}, step=5.0
    )
    held = equivalent(
        spec, "TIC-101.PV", "TIC-101.OP", {"TIC-101": "MAN", "AIC-103": "MAN"}, step=5.0
    )
    assert abs(trimmed.model.gain - 1.6) < 0.005
    assert 268.0 < trimmed.model.deadtime_s < 272.0
    assert trimmed.model.lag_s < 175.0
    assert trimmed.misfit > 5.0 * held.misfit
    assert abs(held.model.gain - 2.0) < 0.005
    feed = equivalent(
        spec,
        "TIC-101.PV",
        "FI-102.PV",
        {"TIC-101": "MAN"},
        step=5.0,
        disturbance="feed_flow",
    )
    assert abs(feed.model.gain + 0.5) < 1e-3
    assert abs(feed.model.deadtime_s - 120.0) < 0.25  # the feed's path, nothing else


def test_the_heater_under_its_o2_trim_is_a_second_order_with_lead() -> None:
    """The same response fitted as a second order with lead: the trim's steady gain, and
    under a seventh of the FOPDT's misfit (the fuel's 2 °C/% at first, the air's
    -0.4 °C/% of it after the trim's own lag: a lead above a second lag)."""
    spec = load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml")
    modes = {"TIC-101": "MAN", "AIC-103": "AUTO"}
    first = equivalent(spec, "TIC-101.PV", "TIC-101.OP", modes, step=5.0)
    second = equivalent(spec, "TIC-101.PV", "TIC-101.OP", modes, step=5.0, model="sopdt")
    m = second.model
    assert m.type == "sopdt"
    assert abs(m.gain - 1.6) < 0.005
    assert m.lead_s > m.lag2_s > 30.0
    assert second.misfit < first.misfit / 7.0


def test_a_second_order_fits_a_nearly_first_order_response_no_worse_than_its_first_order() -> None:
    """The O2 against its damper (the fuel held): 20 s of deadtime and a 30 s lag behind
    the air's 5 s and the damper's 2 s. The second order fitted to it leaves less than
    the first order nested in it, with the same gain. Before, its search started from
    the first order's fit before its deadtime scan (a lag of 1,624 s, far from the 31 s
    the scan finds) and ended at a gain of -16.6 with a lag at the search's bound,
    leaving ten times the first order's misfit."""
    spec = load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml")
    modes = {"AIC-103": "MAN", "TIC-101": "MAN"}
    first = equivalent(spec, "AIC-103.PV", "AIC-103.OP", modes, step=5.0)
    second = equivalent(spec, "AIC-103.PV", "AIC-103.OP", modes, step=5.0, model="sopdt")
    assert second.misfit <= first.misfit
    assert abs(second.model.gain / first.model.gain - 1.0) < 0.01
    assert 20.0 <= second.model.deadtime_s <= first.model.deadtime_s


def test_a_plant_in_routine_operation_is_stepped_with_its_operators_away() -> None:
    """A plant file with a routine (its operators moving TIC-101.OP many times an hour)
    gives the model of the plant without one: no routine move lands in the step."""
    data = yaml.safe_load((ROOT / "config" / "plants" / "pure_deadtime.yaml").read_text())
    quiet = parse_plant(data, "rig")
    data["routine"] = {"moves": [{"loop": "TIC-601", "per_day": 1000, "op_step": [2.0, 5.0]}]}
    busy = parse_plant(data, "rig with a routine")
    modes = {"TIC-601": "MAN"}
    want = equivalent(quiet, "TIC-601.PV", "TIC-601.OP", modes, step=5.0, horizon_s=600.0)
    got = equivalent(busy, "TIC-601.PV", "TIC-601.OP", modes, step=5.0, horizon_s=600.0)
    assert got == want


def test_an_op_its_loop_holds_in_auto_cannot_be_stepped() -> None:
    """An OP written in AUTO is refused by the plant's mode rules: said, not a fit of
    no step."""
    spec = load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml")
    with pytest.raises(SimulationError, match=r"TIC-601\.OP cannot be stepped"):
        equivalent(spec, "TIC-601.PV", "TIC-601.OP", {"TIC-601": "AUTO"}, step=5.0)


def test_an_op_recorded_as_its_mean_over_each_scan() -> None:
    """An OP its controller moves every plant step (the rig in AUTO after an SP step):
    each row's mean is the mean of the OP's values at the plant steps from that row's
    instant to the next row's (each in force over its step), as a twin plant stepped one
    step at a time gives it; the last row's NaN."""
    spec = load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml")
    twins = [Plant(spec), Plant(spec)]
    for plant in twins:
        plant.set_mode_as_operator("TIC-601", Mode.AUTO)
        plant.advance(60.0)
        plant.write("TIC-601.SP", plant.value("TIC-601.SP") + 5.0)
    frame = record_scans(twins[0], 30.0, ["TIC-601.OP"], 3.0, held=["TIC-601.OP"])
    steps = []
    for _ in range(round(33.0 / 0.5)):
        twins[1].advance(0.5)
        steps.append(twins[1].value("TIC-601.OP"))
    ops = np.array(steps)  # at 0.5, 1.0, ... s: the rows are at 3, 6, ... s
    want = [ops[6 * (k + 1) - 1 : 6 * (k + 2) - 1].mean() for k in range(9)]
    col = held_column("TIC-601.OP")
    np.testing.assert_allclose(frame[col].iloc[:9], want, rtol=1e-12)
    assert np.ptp(ops[:30]) > 0.5  # the OP did move within the scans
    assert frame["TIC-601.OP"].tolist() == [ops[6 * (k + 1) - 1] for k in range(10)]
    assert np.isnan(frame[col].iloc[-1])
