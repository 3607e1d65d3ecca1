"""The run tests' settled heaters are copies of one settled per process: each goes on
exactly as a heater settled anew, and none shares its state with another."""

from __future__ import annotations

import math

from agent.sim import Mode, Plant, load_plant_file

from .harness import ROOT, closed_loop_plant, open_loop_plant


def _anew(mode: Mode | None) -> Plant:
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    if mode is not None:
        plant.set_mode_as_operator("TIC-101", mode)
    plant.advance(3600.0)
    return plant


def _same(a: Plant, b: Plant) -> bool:
    return all(
        a.value(n) == b.value(n) or (math.isnan(a.value(n)) and math.isnan(b.value(n)))
        for n in a.tags
    )


def test_a_copied_heater_goes_on_as_one_settled_anew() -> None:
    """Ten minutes on, an OP moved: every tag equal, noise included."""
    for copied, anew in ((open_loop_plant(), _anew(Mode.MAN)), (closed_loop_plant(), _anew(None))):
        for plant in (copied, anew):
            plant.advance(300.0)
            plant.write("TIC-101.OP" if plant.value("TIC-101.MODE") == 0 else "TIC-101.SP", 1.0)
            plant.advance(300.0)
        assert _same(copied, anew)


def test_two_copies_share_nothing() -> None:
    """One copy moved does not move the next."""
    first = open_loop_plant()
    op = first.value("TIC-101.OP")
    first.write("TIC-101.OP", op + 5.0)
    first.advance(60.0)
    assert open_loop_plant().value("TIC-101.OP") == op
