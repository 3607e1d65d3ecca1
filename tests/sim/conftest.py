"""Shared fixtures for the simulated plant's tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.sim import PlantFile, load_plant_file

PLANTS_DIR = Path(__file__).resolve().parents[2] / "config" / "plants"
PLANT_FILES = sorted(PLANTS_DIR.glob("*.yaml"))


@pytest.fixture(scope="session")
def heater_spec() -> PlantFile:
    """The fired heater as shipped."""
    return load_plant_file(PLANTS_DIR / "fired_heater.yaml")
