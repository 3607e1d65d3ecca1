"""The search's start over segments (episodes of history, several runs): each segment's
constant taken out by its means gives the ARX scan of a column of ones per segment —
the same delay, lag and deadtime."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from agent.identify.problem import Layout
from agent.identify.start import _arx_init
from agent.lti import first_order_response

FloatArray = npt.NDArray[np.float64]


def _with_ones_per_segment(
    y: FloatArray, du: FloatArray, layout: Layout, ts: float, d_max: int
) -> tuple[float, float, int]:
    """King eq. 2.19 scanned as the matrix states it: ``y[k+1]`` on ``y[k]``, ``du[k-d]``,
    ``du[k-d-1]`` and one column of ones per segment, over the equations inside a segment
    whose rows are both counted."""
    n = y.size
    assert layout.counted is not None
    segment = np.searchsorted(np.asarray(layout.starts), np.arange(n), side="right") - 1
    first = np.asarray(layout.starts)[segment]
    best: tuple[float, int, FloatArray] | None = None
    for d in range(d_max + 1):
        rows = np.arange(d + 1, n - 1)
        keep = (rows - (d + 1) >= first[rows]) & (segment[rows + 1] == segment[rows])
        rows = rows[keep & layout.counted[rows] & layout.counted[rows + 1]]
        seg = segment[rows]
        ones = [(seg == j).astype(float) for j in np.unique(seg)]
        x = np.column_stack([y[rows], du[rows - d], du[rows - d - 1], *ones])
        coef = np.linalg.lstsq(x, y[rows + 1], rcond=None)[0]
        e = y[rows + 1] - x @ coef
        if best is None or e @ e / rows.size < best[0]:
            best = (float(e @ e) / rows.size, d, coef)
    assert best is not None
    _, d, coef = best
    a, b1, b2 = coef[:3]
    tau = -ts / math.log(a)
    inner = 1.0 - b1 / (b1 + b2) * (1.0 - a)
    eps = min(max(ts + tau * math.log(inner), 0.0), 0.999 * ts) if 0 < inner < 1 else 0.0
    return d * ts + eps, tau, d


def test_the_segments_means_taken_out_are_a_constant_per_segment() -> None:
    """Twenty segments of a FOPDT's answer to steps (gain 0.8, deadtime 22.7 s, lag 45 s,
    scan 1 s, noise 0.05), each at its own level, a few rows not counted: the scan's
    delay is the reference's, its deadtime and lag the same to 1e-9."""
    rng = np.random.default_rng(28)
    ts, n_seg, per = 1.0, 20, 400
    n = n_seg * per
    u = np.repeat(rng.choice([-3.0, 3.0], n // 100), 100)
    y = 0.8 * first_order_response(45.0, 22.7, ts, u) + rng.normal(0.0, 0.05, n)
    starts = tuple(range(0, n, per))
    y += np.repeat(rng.uniform(40.0, 80.0, n_seg), per)  # each segment's own level
    du = u - np.repeat(u[list(starts)], per)  # each segment's input from its start
    layout = Layout(starts, rng.random(n) > 0.02)
    got = _arx_init(y, [du], 0, [0], ts, 40, layout)
    want = _with_ones_per_segment(y, du, layout, ts, 40)
    assert got[2] == want[2]
    np.testing.assert_allclose(got[:2], want[:2], rtol=1e-9)
    assert abs(got[0] - 22.7) < 1.5
