"""Plant files: the shipped ones load, and bad ones get one clear message."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml

from agent.errors import PlantFileError
from agent.sim import load_plant_file, parse_plant

from .conftest import PLANT_FILES, PLANTS_DIR


def heater_data() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load((PLANTS_DIR / "fired_heater.yaml").read_text())
    return data


def test_shipped_plants_are_there() -> None:
    """The heater, the level loops and the problem loops are shipped."""
    names = {p.stem for p in PLANT_FILES}
    assert {"fired_heater", "boiler", "problem_loops"} <= names


@pytest.mark.parametrize("path", PLANT_FILES, ids=lambda p: p.stem)
def test_shipped_plant_loads_and_documents_its_models(path: Path) -> None:
    """Every shipped plant validates and states at least one true model."""
    spec = load_plant_file(path)
    assert spec.true_models
    tags = {lp.tag for lp in spec.loops} | {i.tag for i in spec.indicators}
    for tm in spec.true_models:
        assert tm.pv.split(".")[0] in tags
        assert tm.mv.split(".")[0] in tags


def edit(mutate: Any) -> dict[str, Any]:
    data = copy.deepcopy(heater_data())
    mutate(data)
    return data


BAD_CASES = [
    (
        "negative lag",
        lambda d: d["signals"][0]["paths"][0]["elements"].__setitem__(1, {"lag_s": -4}),
        "signals.0.paths.0.elements.1.lag_s",
        "greater than 0",
    ),
    (
        "two keys in an element",
        lambda d: d["signals"][0]["paths"][0]["elements"].__setitem__(0, {"gain": 1, "lag_s": 2}),
        "signals.0.paths.0.elements.0",
        "exactly one of",
    ),
    (
        "unknown source",
        lambda d: d["signals"][0]["paths"][0].__setitem__("from", "nowhere"),
        "",
        "'nowhere'",
    ),
    (
        "inverted range",
        lambda d: d["loops"][0]["pv"].__setitem__("range", [10, 0]),
        "loops.0.pv.range",
        "low must be below high",
    ),
    ("unknown key", lambda d: d["loops"][0].__setitem__("gian", 3), "loops.0.gian", "Extra inputs"),
    ("bad mode", lambda d: d["loops"][0].__setitem__("mode", "MANUAL"), "loops.0.mode", "MAN"),
    (
        "cascade to itself",
        lambda d: d["loops"][1]["op"].__setitem__("cascade_to", "TIC-101"),
        "",
        "not another loop",
    ),
    (
        "CAS without a primary",
        lambda d: d["loops"][2].__setitem__("mode", "CAS"),
        "",
        "no loop cascades to it",
    ),
    ("scan not a multiple of dt", lambda d: d.__setitem__("scan_s", 1.5), "", "whole multiple"),
    (
        "naive start time",
        lambda d: d.__setitem__("start", "2026-01-05T06:00:00"),
        "start",
        "timezone",
    ),
    (
        "valve and cascade",
        lambda d: d["loops"][1]["op"].__setitem__("valve", {}),
        "loops.1.op",
        "exactly one of",
    ),
    (
        "J above S",
        lambda d: d["loops"][0]["op"]["valve"].update(deadband_pct=1, slip_jump_pct=2),
        "loops.0.op.valve",
        "cannot exceed",
    ),
]


@pytest.mark.parametrize(
    ("name", "mutate", "field", "why"), BAD_CASES, ids=[c[0] for c in BAD_CASES]
)
def test_bad_plant_gets_one_clear_message(name: str, mutate: Any, field: str, why: str) -> None:
    """The error names the field, shows the value and says why, on one line."""
    with pytest.raises(PlantFileError) as info:
        parse_plant(edit(mutate), "heater.yaml")
    err = info.value
    assert err.field == field
    assert why in str(err)
    assert "\n" not in str(err)
    assert str(err).startswith("heater.yaml")


def test_missing_file_and_bad_yaml(tmp_path: Path) -> None:
    """A missing file and a file that is not YAML are PlantFileErrors too."""
    with pytest.raises(PlantFileError, match="cannot read"):
        load_plant_file(tmp_path / "absent.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(PlantFileError, match="not valid YAML"):
        load_plant_file(bad)
    listed = tmp_path / "list.yaml"
    listed.write_text("- 1\n- 2\n")
    with pytest.raises(PlantFileError, match="YAML mapping"):
        load_plant_file(listed)
