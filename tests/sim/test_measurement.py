"""Instrument effects: seeded noise, drift, resolution and analyser sample-and-hold."""

from __future__ import annotations

import numpy as np
import pytest

from agent.sim.measurement import Measurement, MeasurementSpec, tag_seed


def readings(
    spec: MeasurementSpec, seed: int = 1, n: int = 2000, value: float = 10.0
) -> np.ndarray:
    m = Measurement(spec, seed, value)
    return np.array([m.read(float(t), value) for t in range(n)])


def test_noise_is_seeded_and_has_the_stated_sd() -> None:
    """Same seed, same noise; its standard deviation is as configured."""
    a = readings(MeasurementSpec(noise_sd=0.5))
    b = readings(MeasurementSpec(noise_sd=0.5))
    np.testing.assert_array_equal(a, b)
    assert np.std(a) == pytest.approx(0.5, rel=0.05)
    assert not np.array_equal(a, readings(MeasurementSpec(noise_sd=0.5), seed=2))


def test_tag_seeds_differ_and_are_stable() -> None:
    """Each tag has its own stable seed."""
    assert tag_seed(1, "TIC-101.PV") == tag_seed(1, "TIC-101.PV")
    assert tag_seed(1, "TIC-101.PV") != tag_seed(1, "FIC-101.PV")


def test_drift_is_linear_in_time() -> None:
    """0.36 units per hour is 0.0001 per second."""
    r = readings(MeasurementSpec(drift_per_h=0.36), n=3601)
    assert r[-1] - r[0] == pytest.approx(0.36)


def test_resolution_quantises() -> None:
    """Values land on multiples of the resolution."""
    r = readings(MeasurementSpec(noise_sd=0.3, resolution=0.25))
    np.testing.assert_allclose(r / 0.25, np.round(r / 0.25), atol=1e-9)


def test_analyser_samples_holds_and_delays() -> None:
    """A 60 s analyser with 30 s delay shows each sample from 30 s after it was taken."""
    m = Measurement(MeasurementSpec(analyser_interval_s=60.0, analyser_delay_s=30.0), 0, 0.0)
    shown = [m.read(float(t), float(t)) for t in range(200)]
    assert shown[29] == 0.0  # the sample taken at 0 shows at 30
    assert shown[30] == 0.0
    assert shown[89] == 0.0
    assert shown[90] == 60.0  # taken at 60, shown at 90
    assert shown[149] == 60.0
    assert shown[150] == 120.0
