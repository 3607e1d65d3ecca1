"""The simulated plant as a whole: true models, oscillations, DCS rules, scenarios."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from agent.errors import SimulationError
from agent.sim import Mode, Plant, PlantFile, TrueModel, WriteOutcome, load_plant_file
from agent.sim.blocks import Path
from agent.sim.compression import CompressionSpec

from .conftest import PLANT_FILES

TRUE_MODELS = [
    (path.stem, i, tm)
    for path in PLANT_FILES
    for i, tm in enumerate(load_plant_file(path).true_models)
]


def settle_in(spec: PlantFile, conditions: Mapping[str, str]) -> Plant:
    plant = Plant(spec.without_noise())
    for tag, mode in conditions.items():
        assert plant.write(f"{tag}.MODE", float(Mode[mode])) is WriteOutcome.OK
    plant.advance(600.0)
    return plant


def horizon(tm: TrueModel) -> float:
    return 600.0 if tm.type == "integrating" else tm.deadtime_s + 8.0 * max(tm.lag_s, 1.0)


@pytest.mark.parametrize(
    ("plant_name", "index", "tm"), TRUE_MODELS, ids=[f"{p}-{t.pv}-{i}" for p, i, t in TRUE_MODELS]
)
def test_documented_true_model_matches_the_simulation(
    plant_name: str, index: int, tm: TrueModel
) -> None:
    """A noise-free step test reproduces the plant file's true model within its tolerance."""
    spec = next(load_plant_file(p) for p in PLANT_FILES if p.stem == plant_name)
    plant = settle_in(spec, tm.conditions)
    delta = 2.0 if tm.type == "integrating" else 10.0
    pv0, mv0 = plant.value(tm.pv), plant.value(tm.mv)
    assert plant.write(tm.mv, mv0 + delta) is WriteOutcome.OK
    model = Path(tm.elements(), plant.dt_s)
    # At most 20,000 steps: the slow reactor's 16 h lag is matched over its first 11 h
    # (to 1e-9), eight lags would be 128 h of plant time for nothing more.
    n = min(round(horizon(tm) / plant.dt_s), 20_000)
    sim, want = np.empty(n), np.empty(n)
    for k in range(n):
        plant.advance(plant.dt_s)
        sim[k] = plant.value(tm.pv) - pv0
        want[k] = model.step(delta)
    scale = np.max(np.abs(want))
    assert np.max(np.abs(sim - want)) <= tm.tolerance * scale, (
        f"{tm.pv}/{tm.mv}: worst error {np.max(np.abs(sim - want)):.4g} against {scale:.4g}"
    )


def acf_period(x: np.ndarray) -> float:
    """Lag of the first autocorrelation peak after its first zero crossing, in samples."""
    x = x - x.mean()
    acf = np.correlate(x, x, "full")[len(x) - 1 :]
    first_negative = int(np.argmax(acf < 0))
    return float(first_negative + np.argmax(acf[first_negative : first_negative + 2000]))


def test_problem_loops_oscillate_with_the_documented_period() -> None:
    """The sticky valve and the over-tuned loop cycle at the periods the file states."""
    spec = load_plant_file(next(p for p in PLANT_FILES if p.stem == "problem_loops"))
    assert spec.expected.oscillations
    plant = Plant(spec)
    plant.advance(4 * 3600.0)
    for osc in spec.expected.oscillations:
        pv = np.array(plant.historian.archives[f"{osc.tag}.PV"].values[3600:])
        period = acf_period(pv) * spec.scan_s
        assert period == pytest.approx(osc.period_s, rel=0.05), osc.tag


def test_heater_as_shipped_is_steady(heater_spec: PlantFile) -> None:
    """With no disturbance the heater's PVs sit at their SPs within the noise."""
    plant = Plant(heater_spec)
    plant.advance(3600.0)
    pv = np.array(plant.historian.archives["TIC-101.PV"].values[-1800:])
    assert abs(pv.mean() - 350.0) < 0.1
    assert pv.std() < 0.5


def test_two_runs_with_one_seed_are_identical(heater_spec: PlantFile) -> None:
    """Seeded noise and fixed steps: the same plant file gives the same history."""
    a, b = Plant(heater_spec), Plant(heater_spec)
    for p in (a, b):
        p.advance(900.0)
        p.inject_disturbance("feed_flow", 10.0)
        p.advance(900.0)
    for tag in a.historian.archives:
        assert a.historian.archives[tag].values == b.historian.archives[tag].values


class TestDcsWriteRules:
    """OP only in MAN, SP only in AUTO, modes and limits as a DCS enforces them."""

    def test_op_only_in_man(self, heater_spec: PlantFile) -> None:
        """The OP of a loop in AUTO is refused; in MAN it is taken."""
        plant = Plant(heater_spec)
        assert plant.write("AIC-103.OP", 55.0) is WriteOutcome.NOT_WRITABLE
        assert plant.write("AIC-103.MODE", float(Mode.MAN)) is WriteOutcome.OK
        assert plant.write("AIC-103.OP", 55.0) is WriteOutcome.OK
        assert plant.value("AIC-103.OP") == 55.0

    def test_sp_only_in_auto(self, heater_spec: PlantFile) -> None:
        """SP writes are refused in MAN and CAS, taken in AUTO."""
        plant = Plant(heater_spec)
        assert plant.write("FIC-101.SP", 5.5) is WriteOutcome.NOT_WRITABLE  # CAS
        assert plant.write("TIC-101.SP", 355.0) is WriteOutcome.OK
        plant.write("TIC-101.MODE", float(Mode.MAN))
        assert plant.write("TIC-101.SP", 356.0) is WriteOutcome.NOT_WRITABLE

    def test_limits_and_modes(self, heater_spec: PlantFile) -> None:
        """Out-of-range values and impossible modes are refused; the PV is read-only."""
        plant = Plant(heater_spec)
        plant.write("AIC-103.MODE", float(Mode.MAN))
        assert plant.write("AIC-103.OP", 100.5) is WriteOutcome.OUT_OF_RANGE
        assert plant.write("AIC-103.OP", float("nan")) is WriteOutcome.OUT_OF_RANGE
        assert plant.write("TIC-101.SP", 460.0) is WriteOutcome.OUT_OF_RANGE
        assert plant.write("AIC-103.MODE", float(Mode.CAS)) is WriteOutcome.OUT_OF_RANGE
        assert plant.write("AIC-103.MODE", 7.0) is WriteOutcome.OUT_OF_RANGE
        assert plant.write("TIC-101.PV", 300.0) is WriteOutcome.NOT_WRITABLE
        assert plant.write("XIC-999.OP", 1.0) is WriteOutcome.UNKNOWN
        assert plant.write("TIC-101.KC", 0.0) is WriteOutcome.OUT_OF_RANGE
        assert plant.write("TIC-101.TI", 300.0) is WriteOutcome.OK
        assert plant.value("TIC-101.TI") == 300.0

    def test_primary_initialises_while_secondary_is_not_in_cas(
        self, heater_spec: PlantFile
    ) -> None:
        """With FIC-101 in AUTO, TIC-101's OP tracks FIC-101's SP and cannot be written."""
        plant = Plant(heater_spec)
        plant.write("FIC-101.MODE", float(Mode.AUTO))
        plant.write("TIC-101.MODE", float(Mode.MAN))
        assert plant.write("TIC-101.OP", 60.0) is WriteOutcome.NOT_WRITABLE
        assert plant.write("FIC-101.SP", 6.0) is WriteOutcome.OK
        plant.advance(5.0)
        assert plant.value("TIC-101.OP") == pytest.approx(60.0)
        # Back to CAS: the secondary's SP does not bump.
        plant.write("FIC-101.MODE", float(Mode.CAS))
        plant.advance(1.0)
        assert plant.value("FIC-101.SP") == pytest.approx(6.0)


class TestScenarios:
    """Disturbances, bad status, frozen values and compression, as tests need them."""

    def test_feed_disturbance_cools_the_heater_after_its_deadtime(
        self, heater_spec: PlantFile
    ) -> None:
        """More feed lowers the outlet temperature, not before the 120 s deadtime."""
        plant = Plant(heater_spec.without_noise())
        plant.write("TIC-101.MODE", float(Mode.MAN))
        plant.advance(60.0)
        t0 = plant.value("TIC-101.PV")
        plant.inject_disturbance("feed_flow", 20.0)
        plant.advance(119.0)
        assert plant.value("TIC-101.PV") == pytest.approx(t0, abs=1e-9)
        plant.advance(1200.0)
        assert plant.value("TIC-101.PV") < t0 - 5.0
        assert plant.value("FI-102.PV") == pytest.approx(140.0)

    def test_bad_status_is_recorded_and_holds_the_controller(self, heater_spec: PlantFile) -> None:
        """A bad PV reads not-good, is archived as bad, and the loop holds its OP."""
        plant = Plant(heater_spec)
        plant.set_bad("AIC-103.PV", True)
        op = plant.value("AIC-103.OP")
        plant.advance(30.0)
        assert not plant.is_good("AIC-103.PV")
        assert plant.value("AIC-103.OP") == op
        archive = plant.historian.archives["AIC-103.PV"]
        assert archive.good[-1] is False
        plant.set_bad("AIC-103.PV", False)
        plant.advance(2.0)
        assert archive.good[-1] is True

    def test_frozen_value_does_not_move(self, heater_spec: PlantFile) -> None:
        """A frozen PV holds while the process moves underneath it."""
        plant = Plant(heater_spec)
        plant.freeze("FI-102.PV", True)
        held = plant.value("FI-102.PV")
        plant.inject_disturbance("feed_flow", 15.0)
        plant.advance(60.0)
        assert plant.value("FI-102.PV") == held
        plant.freeze("FI-102.PV", False)
        plant.advance(1.0)
        assert plant.value("FI-102.PV") == pytest.approx(135.0, abs=2.0)

    def test_compression_thins_the_archive(self, heater_spec: PlantFile) -> None:
        """Every scan is archived with compression off, far fewer with it on."""
        plant = Plant(heater_spec)
        plant.set_compression("TIC-101.PV", CompressionSpec(True, 0.5, 1.0))
        plant.advance(3600.0)
        on = len(plant.historian.archives["TIC-101.PV"].read(0.0, plant.t_s))
        off = len(plant.historian.archives["FI-102.PV"].read(0.0, plant.t_s))
        assert off == 3601
        assert on < off / 10

    def test_scenarios_refuse_unknown_names(self, heater_spec: PlantFile) -> None:
        """Unknown disturbances and tags are SimulationErrors that say what exists."""
        plant = Plant(heater_spec)
        with pytest.raises(SimulationError, match="feed_flow"):
            plant.inject_disturbance("steam", 1.0)
        with pytest.raises(SimulationError, match="no tag"):
            plant.set_bad("TIC-999.PV", True)
        with pytest.raises(SimulationError, match="not historised"):
            plant.set_compression("TIC-101.KC", CompressionSpec(True, 1.0, 1.0))
        with pytest.raises(SimulationError, match="finite"):
            plant.advance(float("inf"))
