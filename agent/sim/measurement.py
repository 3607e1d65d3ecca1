"""Measurement effects between the process and the PV a DCS shows.

In order: slow linear drift, seeded Gaussian noise, an analyser's sample-and-hold with
its own analysis delay, and the instrument's resolution (quantisation). Each instrument
has its own random generator seeded from the plant seed and the tag name, so adding a tag
does not change the noise of the others.
"""

from __future__ import annotations

import math
import zlib
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["Measurement", "MeasurementSpec", "tag_seed"]


def tag_seed(plant_seed: int, tag: str) -> int:
    """Stable per-tag seed (independent of Python's hash randomisation)."""
    return (plant_seed * 1_000_003 + zlib.crc32(tag.encode())) % 2**63


@dataclass(frozen=True)
class MeasurementSpec:
    """How an instrument distorts the true value.

    Attributes
    ----------
    noise_sd
        Standard deviation of white Gaussian noise, engineering units.
    drift_per_h
        Linear drift, engineering units per hour.
    resolution
        Quantisation step, engineering units (0 for none).
    analyser_interval_s
        Sample interval of an analyser, s (0: continuous instrument).
    analyser_delay_s
        Time from taking a sample to showing its result, s.
    """

    noise_sd: float = 0.0
    drift_per_h: float = 0.0
    resolution: float = 0.0
    analyser_interval_s: float = 0.0
    analyser_delay_s: float = 0.0


class Measurement:
    """A stateful instrument.

    Parameters
    ----------
    spec
        The distortions.
    seed
        Seed of the noise generator.
    initial
        True value at t = 0, shown until the first analyser result.
    """

    def __init__(self, spec: MeasurementSpec, seed: int, initial: float) -> None:
        self.spec = spec
        self._rng = np.random.default_rng(seed)
        self._pending: deque[tuple[float, float]] = deque()
        self._shown = self._finish(initial)
        self._next_sample = 0.0

    def _finish(self, value: float) -> float:
        r = self.spec.resolution
        return round(value / r) * r if r > 0.0 else value

    def read(self, t_s: float, true_value: float) -> float:
        """Return the value shown at time ``t_s`` for the true value at that time.

        Parameters
        ----------
        t_s
            Simulation time, s (non-decreasing between calls).
        true_value
            The process value, engineering units.
        """
        spec = self.spec
        value = true_value + spec.drift_per_h * t_s / 3600.0
        if spec.noise_sd > 0.0:
            value += spec.noise_sd * float(self._rng.standard_normal())
        if spec.analyser_interval_s <= 0.0:
            self._shown = self._finish(value)
            return self._shown
        if t_s + 1e-9 >= self._next_sample:
            self._pending.append((t_s + spec.analyser_delay_s, value))
            self._next_sample += spec.analyser_interval_s * math.floor(
                (t_s - self._next_sample) / spec.analyser_interval_s + 1.0 + 1e-9
            )
        while self._pending and self._pending[0][0] <= t_s + 1e-9:
            self._shown = self._finish(self._pending.popleft()[1])
        return self._shown
