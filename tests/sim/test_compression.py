"""Historian compression: swinging door never errs by more than CompDev."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.sim.compression import CompressionSpec, compress
from agent.sim.historian import TagArchive


def max_error(points: list[tuple[float, float]], archived: list[tuple[float, float]]) -> float:
    t = np.array([p[0] for p in points])
    v = np.array([p[1] for p in points])
    ta = np.array([p[0] for p in archived])
    va = np.array([p[1] for p in archived])
    return float(np.max(np.abs(np.interp(t, ta, va) - v)))


@settings(max_examples=200, deadline=None)
@given(
    values=st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=2, max_size=300),
    comp_dev=st.floats(0.0, 50.0),
)
def test_swinging_door_error_never_exceeds_compdev(values: list[float], comp_dev: float) -> None:
    """Interpolating the archive reproduces every scan within CompDev."""
    points = [(float(i), v) for i, v in enumerate(values)]
    archived = compress(points, CompressionSpec(True, 0.0, comp_dev))
    assert archived[0] == points[0]
    assert archived[-1] == points[-1]
    assert max_error(points, archived) <= comp_dev * (1 + 1e-9) + 1e-9


@settings(max_examples=100, deadline=None)
@given(steps=st.lists(st.floats(-5, 5, allow_nan=False), min_size=2, max_size=200))
def test_random_walk_with_irregular_times(steps: list[float]) -> None:
    """The guarantee holds for uneven scan times too."""
    t = np.cumsum(np.abs(np.array(steps)) + 0.1)
    v = np.cumsum(steps)
    points = list(zip(t.tolist(), v.tolist(), strict=True))
    archived = compress(points, CompressionSpec(True, 0.0, 1.0))
    assert max_error(points, archived) <= 1.0 + 1e-9


def test_off_keeps_every_scan() -> None:
    """Compression off archives each point as it comes."""
    points = [(float(i), 1.0) for i in range(50)]
    assert compress(points, CompressionSpec(False, 5.0, 5.0)) == points


def test_on_reduces_a_smooth_signal_to_few_points() -> None:
    """A ramp needs only its end points; a noisy flat line only a handful."""
    ramp = [(float(i), 0.5 * i) for i in range(1000)]
    assert len(compress(ramp, CompressionSpec(True, 0.0, 0.1))) == 2
    rng = np.random.default_rng(0)
    flat = [(float(i), float(x)) for i, x in enumerate(rng.normal(0.0, 0.1, 1000))]
    assert len(compress(flat, CompressionSpec(True, 0.2, 0.5))) < 100


def test_exception_passes_the_value_before_a_step() -> None:
    """A step after a flat stretch is archived as a step, not a ramp."""
    points = [(float(i), 0.0) for i in range(10)] + [(10.0, 5.0), (11.0, 5.0)]
    archived = compress(points, CompressionSpec(True, 0.5, 0.1))
    assert (9.0, 0.0) in archived
    assert (10.0, 5.0) in archived


@settings(max_examples=60, deadline=None)
@given(
    values=st.lists(st.floats(-10.0, 10.0, allow_nan=False), min_size=1, max_size=120),
    comp_dev=st.sampled_from([0.0, 0.5, 3.0]),
    bad=st.sets(st.integers(0, 119), max_size=5),
    window=st.tuples(st.floats(-5.0, 125.0), st.floats(-5.0, 125.0)),
    last=st.integers(1, 10),
)
def test_the_latest_points_of_a_range_are_its_last_ones(
    values: list[float],
    comp_dev: float,
    bad: set[int],
    window: tuple[float, float],
    last: int,
) -> None:
    """A backward read's few latest points (stored ones, bad ones, and the compressor's
    pending ones after them) are the last of the whole range's."""
    archive = TagArchive(CompressionSpec(comp_dev > 0.0, 0.0, comp_dev))
    for i, v in enumerate(values):
        archive.record(float(i), v, i not in bad)
    lo, hi = sorted(window)
    whole = archive.read(lo, hi)
    assert archive.read(lo, hi, last=last) == whole[max(len(whole) - last, 0) :]
