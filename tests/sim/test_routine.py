"""Routine operation of the simulated plant: operators' moves in the loop's mode, spells in
MAN, feed steps and a slow gain drift, all from the seed and all logged (issue 28)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from agent.errors import PlantFileError, SimulationError
from agent.sim import Plant
from agent.sim.pid import Mode
from agent.sim.plantfile import parse_plant
from agent.sim.routine import DAY_S, RoutineEvent

ROOT = Path(__file__).resolve().parents[2]
FUEL_GAIN = 0.8  # the rig's pipe_temp per % of TIC-601.OP


def rig_with_routine(routine: dict[str, Any], *, noise: bool = True) -> Plant:
    """The pure-deadtime rig at a 3 s step, with a feed (a disturbance into its PV) and
    ``routine``; TIC-601 starts in AUTO so that operators move its SP and its spells in MAN
    come and go."""
    data = yaml.safe_load((ROOT / "config" / "plants" / "pure_deadtime.yaml").read_text())
    data.update(dt_s=3.0, scan_s=3.0, routine=routine)
    data["disturbances"] = [{"name": "feed", "base": 10.0, "units": "m3/h"}]
    data["signals"][0]["paths"].append(
        {"from": "feed", "elements": [{"gain": -0.5}, {"deadtime_s": 12.0}, {"lag_s": 60.0}]}
    )
    data["loops"][0]["mode"] = "AUTO"
    if not noise:
        data["loops"][0]["pv"]["noise_sd"] = 0.0
    data.pop("true_models")
    return Plant(parse_plant(data, "routine rig"))


DAY = {
    "moves": [{"loop": "TIC-601", "per_day": 12, "op_step": [1.0, 3.0], "sp_step": [0.5, 2.0]}],
    "manual": [{"loop": "TIC-601", "per_day": 3, "hours": [1.0, 2.0]}],
    "feeds": [{"disturbance": "feed", "per_day": 4, "step": [0.5, 1.5], "band": 4.0}],
}


def _kinds(log: list[RoutineEvent], kind: str) -> list[RoutineEvent]:
    return [e for e in log if e.kind == kind]


def test_a_routine_day_is_the_same_from_the_same_seed() -> None:
    """Two plants of one file log the same events at the same times, and their PVs agree."""
    a, b = rig_with_routine(DAY), rig_with_routine(DAY)
    a.advance(2 * DAY_S)
    b.advance(2 * DAY_S)
    assert a.routine is not None
    assert b.routine is not None
    assert a.routine.log == b.routine.log
    assert len(a.routine.log) > 20
    assert a.value("TIC-601.PV") == b.value("TIC-601.PV")


def test_operators_move_the_op_in_man_and_the_sp_in_auto() -> None:
    """Every OP move happens in a spell in MAN, every SP move in AUTO; each spell in MAN
    lasts within its hours and ends back in AUTO; the moves stay near their band."""
    plant = rig_with_routine(DAY)
    plant.advance(3 * DAY_S)
    assert plant.routine is not None
    log = plant.routine.log
    spells: list[tuple[float, float]] = []
    for e in _kinds(log, "mode"):
        if e.after == Mode.MAN:
            spells.append((e.t_s, float("inf")))
        else:
            spells[-1] = (spells[-1][0], e.t_s)
    assert len(spells) >= 3
    for start, end in spells[:-1]:
        assert 3600.0 <= end - start <= 2 * 3600.0 + 3.0

    def in_man(t: float) -> bool:
        return any(s <= t < e for s, e in spells)

    ops, sps = _kinds(log, "op"), _kinds(log, "sp")
    assert ops
    assert sps
    assert all(in_man(e.t_s) for e in ops)
    assert not any(in_man(e.t_s) for e in sps)
    assert all(1.0 <= abs(e.after - e.before) <= 3.0 for e in ops)
    assert all(abs(e.after - 50.0) <= 10.0 / 2 + 3.0 for e in ops)


def test_the_historian_holds_what_the_operators_did() -> None:
    """The feed's steps are in the PV's response, and each SP move is in the SP's history
    at its time (what a discovery reads back)."""
    plant = rig_with_routine(DAY)
    plant.advance(DAY_S)
    assert plant.routine is not None
    feeds = _kinds(plant.routine.log, "feed")
    assert feeds
    assert plant.disturbance("feed") == pytest.approx(feeds[-1].after)
    archive = plant.historian.archives["TIC-601.SP"]
    for e in _kinds(plant.routine.log, "sp"):
        [point] = archive.read(e.t_s, e.t_s)
        assert point.value == pytest.approx(e.after), e


def test_a_gain_drifts_from_its_day_over_its_hours() -> None:
    """A 20 % drift of the OP's path from day 1 over 2 h: the steady-state response of the
    PV to an OP step is 0.8 before and 0.96 after, and the drift is logged as it goes."""
    drift = {"drift": [{"signal": "pipe_temp", "from": "TIC-601.valve", "ratio": 1.2,
                        "from_day": 1.0, "over_h": 2.0}]}  # fmt: skip
    gains = []
    for at_s in (0.5 * DAY_S, 1.5 * DAY_S):
        plant = rig_with_routine(drift, noise=False)
        plant.set_mode_as_operator("TIC-601", Mode.MAN)
        plant.advance(at_s)
        before = plant.value("TIC-601.PV")
        plant.write("TIC-601.OP", 55.0)
        plant.advance(1800.0)
        gains.append((plant.value("TIC-601.PV") - before) / 5.0)
    assert gains[0] == pytest.approx(FUEL_GAIN, rel=1e-6)
    assert gains[1] == pytest.approx(1.2 * FUEL_GAIN, rel=1e-6)
    assert plant.routine is not None
    drifted = _kinds(plant.routine.log, "drift")
    assert [round(e.after, 6) for e in drifted][-1] == 1.2
    assert drifted[0].t_s >= DAY_S
    assert drifted[-1].t_s <= DAY_S + 2 * 3600.0 + 3.0
    assert len(drifted) >= 2  # hourly while it changes, and when done


@pytest.mark.parametrize(
    ("routine", "said"),
    [
        ({"moves": [{"loop": "TIC-999", "per_day": 1, "op_step": [1, 2]}]}, "TIC-999"),
        ({"feeds": [{"disturbance": "steam", "per_day": 1, "step": [1, 2], "band": 3}]}, "steam"),
        (
            {"drift": [{"signal": "pipe_temp", "from": "feed2", "ratio": 1.1, "from_day": 1}]},
            "feed2",
        ),
    ],
)
def test_a_routine_naming_what_the_plant_lacks_is_refused(
    routine: dict[str, Any], said: str
) -> None:
    """A loop, disturbance or path the plant does not have: one sentence naming it."""
    with pytest.raises(SimulationError, match=said):
        rig_with_routine(routine)


def test_a_bad_routine_field_is_one_clear_message() -> None:
    """A rate of events per day that is not positive is refused with its field."""
    with pytest.raises(PlantFileError, match="per_day"):
        rig_with_routine({"moves": [{"loop": "TIC-601", "per_day": 0, "op_step": [1, 2]}]})
