"""The Cramér-Rao bound of several segments fitted as one (episodes of routine
operation): each segment's own bias and initial state cost it their share, and the
segments' information adds up."""

from __future__ import annotations

import numpy as np
import pytest

from agent.identify import ProcessModel, fit
from agent.identify.crb import cramer_rao, cramer_rao_segments

MODEL = ProcessModel("fopdt", 0.8, 22.7, 45.0)
TS = 3.0


def _step(n: int, at: int, size: float) -> np.ndarray:
    u = np.zeros(n)
    u[at:] = size
    return u


def test_one_segment_is_the_bound_of_its_record() -> None:
    """One segment: the single record's bound, to rounding."""
    u = _step(400, 100, 3.0)
    one, seg = cramer_rao(MODEL, u, TS, 0.05), cramer_rao_segments(MODEL, [u], TS, 0.05)
    for name in ("gain", "deadtime_s", "lag_s"):
        assert getattr(seg, name) == pytest.approx(getattr(one, name), rel=1e-9)


def test_segments_add_their_information() -> None:
    """Two like segments: each standard error over √2; a segment with no move adds none."""
    u = _step(400, 100, 3.0)
    one = cramer_rao_segments(MODEL, [u], TS, 0.05)
    two = cramer_rao_segments(MODEL, [u, u], TS, 0.05)
    still = cramer_rao_segments(MODEL, [u, np.zeros(400)], TS, 0.05)
    assert two.gain == pytest.approx(one.gain / np.sqrt(2.0), rel=1e-9)
    assert still.gain == pytest.approx(one.gain, rel=1e-9)


def test_the_bound_is_what_the_fit_of_the_segments_achieves() -> None:
    """Monte Carlo: the gain's spread over 20 noise seeds of a fit of three step
    segments, each with its own bias, is the bound within its sampling error."""
    us = [_step(300, 60, size) for size in (2.0, -3.0, 1.5)]
    bound = cramer_rao_segments(MODEL, us, TS, 0.05)
    rng = np.random.default_rng(5)
    gains = []
    for _ in range(20):
        ys = [
            MODEL.simulate(u, TS) + 10.0 * k + rng.normal(0.0, 0.05, u.size)
            for k, u in enumerate(us)
        ]
        segments, start = [], 0
        for u in us:
            segments.append((start, start + u.size))
            start += u.size
        result = fit(
            np.concatenate(ys), {"mv": np.concatenate(us)}, TS, model="fopdt", segments=segments
        )
        gains.append(result.paths[0].model.gain)
    spread = float(np.std(gains, ddof=1))
    assert spread == pytest.approx(bound.gain, rel=0.4)  # 20 seeds: ±32 % at 2 SDs (40: 0.95)
