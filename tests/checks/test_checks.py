"""Pre-test checks as pure functions, fed with the simulated plants' own history."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.checks import (
    Status,
    compression_from_data,
    compression_from_properties,
    frozen,
    in_range,
    oscillation,
    quality,
    room_to_move,
    saturated,
    steady_state,
    stiction_suspected,
)
from agent.sim import Plant, load_plant_file
from agent.sim.compression import CompressionSpec

PLANTS = Path(__file__).resolve().parents[2] / "config" / "plants"


def history(plant: Plant, tag: str, last: int) -> tuple[np.ndarray, np.ndarray]:
    a = plant.historian.archives[tag]
    return np.array(a.times[-last:]), np.array(a.values[-last:])


@pytest.fixture(scope="module")
def heater() -> Plant:
    plant = Plant(load_plant_file(PLANTS / "fired_heater.yaml"))
    plant.advance(3600.0)
    return plant


@pytest.fixture(scope="module")
def problems() -> Plant:
    plant = Plant(load_plant_file(PLANTS / "problem_loops.yaml"))
    plant.advance(3 * 3600.0)
    return plant


@pytest.mark.parametrize("tag", ["TIC-101.PV", "FIC-101.PV", "AIC-103.PV", "TIC-101.OP"])
def test_the_shipped_heater_is_steady_and_not_oscillating(heater: Plant, tag: str) -> None:
    """Every loop of the heater as shipped passes steady state and oscillation."""
    t, x = history(heater, tag, 1800)
    assert steady_state(tag, t, x).status is Status.PASS
    assert oscillation(tag, x, 1.0).status is Status.PASS


def test_a_moving_loop_fails_steady_state() -> None:
    """Ten minutes after an OP move the heater is still ramping: FAIL, with the drift."""
    plant = Plant(load_plant_file(PLANTS / "fired_heater.yaml"))
    plant.write("TIC-101.MODE", 0.0)
    plant.advance(600.0)
    plant.write("TIC-101.OP", 52.0)
    plant.advance(600.0)
    t, x = history(plant, "TIC-101.PV", 900)
    result = steady_state("TIC-101.PV", t, x)
    assert result.status is Status.FAIL
    assert "drifts" in result.message or "moving" in result.message


def test_a_slow_drift_is_caught_by_the_slope_test() -> None:
    """A drift far below the noise per sample but 3.6 sd over the window fails."""
    t = np.arange(1800.0)
    x = 350.0 + np.random.default_rng(0).normal(0.0, 0.25, 1800) + 0.0005 * t
    result = steady_state("TI-1.PV", t, x)
    assert result.status is Status.FAIL
    assert "drifts" in result.message


@pytest.mark.parametrize(("tag", "period_s"), [("FIC-401", 135.0), ("TIC-501", 143.0)])
def test_problem_loops_fail_oscillation_with_the_right_period(
    problems: Plant, tag: str, period_s: float
) -> None:
    """The sticky valve and the over-tuned loop fail, period within 10 % of the file's."""
    for param in ("PV", "OP"):
        _, x = history(problems, f"{tag}.{param}", 3600)
        result = oscillation(f"{tag}.{param}", x, 1.0)
        assert result.status is Status.FAIL
        got = float(result.message.split("period ")[1].split(" s")[0])
        assert got == pytest.approx(period_s, rel=0.10)


def test_stiction_is_suspected_only_for_the_sticky_valve(problems: Plant) -> None:
    """Horch's test: odd OP-PV correlation on FIC-401, even on the over-tuned TIC-501."""
    _, op = history(problems, "FIC-401.OP", 3600)
    _, pv = history(problems, "FIC-401.PV", 3600)
    assert stiction_suspected("FIC-401", op, pv).status is Status.WARN
    _, op = history(problems, "TIC-501.OP", 3600)
    _, pv = history(problems, "TIC-501.PV", 3600)
    assert stiction_suspected("TIC-501", op, pv).status is Status.PASS


def test_compression_on_fails_and_off_passes(heater: Plant) -> None:
    """The data test on history and the property test agree with the archive's settings."""
    plant = Plant(load_plant_file(PLANTS / "fired_heater.yaml"))
    plant.set_compression("TIC-101.PV", CompressionSpec(True, 0.5, 1.0))
    plant.advance(3600.0)
    t_on = [p.t_s for p in plant.historian.archives["TIC-101.PV"].read(0.0, plant.t_s)]
    t_off = [p.t_s for p in plant.historian.archives["FI-102.PV"].read(0.0, plant.t_s)]
    assert compression_from_data("TIC-101.PV", t_on, 1.0).status is Status.FAIL
    assert compression_from_data("FI-102.PV", t_off, 1.0).status is Status.PASS
    assert compression_from_properties("TIC-101.PV", True, 1.0).status is Status.FAIL
    assert compression_from_properties("FI-102.PV", False, 0.0).status is Status.PASS


def test_health_checks() -> None:
    """Bad status, frozen value, out of range and saturation each FAIL with a message."""
    assert quality("X", [True] * 9 + [False]).status is Status.FAIL
    assert quality("X", [True] * 10).status is Status.PASS
    assert frozen("X", np.full(100, 5.0)).status is Status.FAIL
    assert frozen("X", np.linspace(0, 1, 100)).status is Status.PASS
    assert in_range("X", [1.0, 2.0, 11.0], (0.0, 10.0)).status is Status.FAIL
    assert in_range("X", [1.0, 2.0], (0.0, 10.0)).status is Status.PASS
    assert (
        saturated("X", np.r_[np.full(20, 100.0), np.full(80, 50.0)], (0, 100)).status is Status.FAIL
    )
    assert saturated("X", np.full(100, 50.0), (0, 100)).status is Status.PASS


def test_frozen_tag_in_the_plant_fails(heater: Plant) -> None:
    """A transmitter frozen by the scenario shows as frozen in its history."""
    plant = Plant(load_plant_file(PLANTS / "fired_heater.yaml"))
    plant.advance(60.0)
    plant.freeze("TIC-101.PV", True)
    plant.advance(600.0)
    _, x = history(plant, "TIC-101.PV", 600)
    assert frozen("TIC-101.PV", x).status is Status.FAIL


def quantised(true_value: float, noise_sd: float, n: int, seed: int) -> np.ndarray:
    """A steady instrument of resolution 0.1 reading ``true_value`` with noise."""
    rng = np.random.default_rng(seed)
    out: np.ndarray = np.round((true_value + noise_sd * rng.standard_normal(n)) / 0.1) * 0.1
    return out


def test_a_steady_quantised_instrument_is_not_called_stuck() -> None:
    """The lab thermistor: resolution 0.1, noise 0.015, sitting near 21.41. Before the
    window it changed now and then, so 100 unchanged scans are likely: WARN (steady at
    its resolution). A transmitter that changed every scan before and none since: FAIL."""
    before = quantised(21.41, 0.015, 2000, 1)
    p_change = float(np.mean(np.diff(before) != 0))
    assert 0.0 < p_change < 0.02  # the premise: it does change, rarely
    window = np.full(100, before[-1])
    steady = frozen("TI-2.PV", window, before=before)
    assert steady.status is Status.WARN, steady.message
    assert "steady at its resolution" in steady.message
    noisy_before = 21.4 + 0.1 * np.random.default_rng(2).standard_normal(2000)
    stuck = frozen("TI-2.PV", window, before=noisy_before)
    assert stuck.status is Status.FAIL
    assert "stuck since" in stuck.message
    # Never changed, before or in the window: a CV is NO-GO, a DV a warning.
    still = np.full(500, 21.4)
    assert frozen("TI-2.PV", window, before=still).status is Status.FAIL
    dv = frozen("TI-2.PV", window, before=still, disturbance=True)
    assert dv.status is Status.WARN
    assert "DV" in dv.message


def test_room_to_move() -> None:
    """An MV at 50 with limits 30-70 has room for ±5 but not for ±25."""
    assert room_to_move("TIC-101.OP", 50.0, 30.0, 70.0, 5.0).status is Status.PASS
    result = room_to_move("TIC-101.OP", 50.0, 30.0, 70.0, 25.0)
    assert result.status is Status.FAIL
    assert "room" in result.message
    assert result.to_dict()["status"] == "FAIL"


@pytest.mark.parametrize("seed", range(20))
def test_white_noise_is_not_an_oscillation(seed: int) -> None:
    """Noise whose autocorrelation crosses zero every sample or two is not a cycle."""
    noise = np.random.default_rng(seed).normal(0.0, 0.25, 900)
    assert oscillation("TIC-101.PV", noise, 1.0).status is Status.PASS


def test_a_check_on_a_bad_value_is_still_json() -> None:
    """A check of a tag with no good value (NaN) writes null, not invalid JSON."""
    import json

    result = room_to_move("TIC-101.OP", float("nan"), 30.0, 70.0, 5.0)
    assert result.status is Status.FAIL
    assert json.loads(json.dumps(result.to_dict(), allow_nan=False))["value"] is None


def test_room_to_move_beside_a_soft_limit_needs_only_the_margin() -> None:
    """A CV at 60.1 with a hard high of 62: no room for ±2.4 on its own; with a soft high
    of 61.2 the test holds it there, and the 0.8 left to the hard limit covers a margin
    of 0.6 but not one of 1.0 (the low side still needs its full room)."""
    bare = room_to_move("TIC-601.PV", 60.1, 50.0, 62.0, 2.4, 0.6)
    assert bare.status is Status.FAIL
    soft = room_to_move("TIC-601.PV", 60.1, 50.0, 62.0, 2.4, 0.6, (None, 61.2))
    assert soft.status is Status.PASS, soft.message
    assert "soft limits" in soft.message
    tight = room_to_move("TIC-601.PV", 60.1, 50.0, 62.0, 2.4, 1.0, (None, 61.2))
    assert tight.status is Status.FAIL
    assert "soft high limit 61.2 leaves 0.8" in tight.message
    low_side = room_to_move("TIC-601.PV", 60.1, 59.0, 62.0, 2.4, 0.6, (None, 61.2))
    assert low_side.status is Status.FAIL
    assert "low limit 59" in low_side.message


def test_a_cv_already_beyond_its_soft_limit_or_its_hard_one_has_no_room() -> None:
    """Beside a soft limit the CV must still start inside it (and so inside the hard
    limit): 63.4 and 70 are beyond a soft high of 62.5."""
    for value in (63.4, 70.0):
        result = room_to_move("TIC-601.PV", value, 50.0, 63.5, 2.4, 0.5, (None, 62.5))
        assert result.status is Status.FAIL, value
        assert "already beyond its soft high limit 62.5" in result.message
