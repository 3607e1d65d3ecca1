"""Which segments of a record each input moves in: what a joint fit's start reads to fit
each path first where it moves alone (issue 28: a closed loop's OP and its DV).

In history, an input that stands still in a segment (a DV with only its noise while an
SP was stepped) says nothing there of its path's dynamics; and where two inputs move
together (an OP answering a feed step through its controller), their single-path fits
are confounded. A path fitted first over the segments where it moves and the others do
not starts the joint fit from its own response.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numpy.lib.stride_tricks import sliding_window_view

from agent.identify.problem import Layout

__all__ = ["MOVE_FRACTION", "MOVE_SCANS", "alone_segments", "moving_segments"]

#: Rows in the running median that smooths an input's noise before its range is taken.
MOVE_SCANS = 10

#: An input moves in a segment when its smoothed range there is more than this fraction
#: of its largest smoothed range in any segment.
MOVE_FRACTION = 0.2

BoolArray = npt.NDArray[np.bool_]


def _spans(layout: Layout, n: int) -> list[tuple[int, int]]:
    starts = layout.starts
    return list(zip(starts, (*starts[1:], n), strict=True))


def _smoothed_range(x: npt.NDArray[np.float64]) -> float:
    """The range of ``x``'s running median of :data:`MOVE_SCANS` rows (of ``x`` itself
    when shorter): a still input's noise has a small one, a move does not."""
    if x.size < MOVE_SCANS:
        return float(np.ptp(x)) if x.size else 0.0
    return float(np.ptp(np.median(sliding_window_view(x, MOVE_SCANS), axis=1)))


def moving_segments(dus: list[npt.NDArray[np.float64]], layout: Layout) -> BoolArray:
    """One row per input, one column per segment: whether the input moves there.

    Parameters
    ----------
    dus
        Each input's deviations, the segments end to end (as the fit lays them out).
    layout
        Where the segments start.

    Returns
    -------
    numpy.ndarray
        Booleans, shape ``(len(dus), segments)``: the input's smoothed range in the
        segment exceeds :data:`MOVE_FRACTION` of its largest in any segment.
    """
    n = len(dus[0]) if dus else 0
    spans = _spans(layout, n)
    out = np.zeros((len(dus), len(spans)), dtype=bool)
    for i, du in enumerate(dus):
        ranges = np.array([_smoothed_range(du[a:b]) for a, b in spans])
        top = float(ranges.max()) if ranges.size else 0.0
        out[i] = ranges > MOVE_FRACTION * top if top > 0 else False
    return out


def alone_segments(moving: BoolArray) -> BoolArray:
    """From :func:`moving_segments`: where each input moves and no other does."""
    others = moving.sum(axis=0, keepdims=True) - moving.astype(int)
    alone: BoolArray = moving & (others == 0)
    return alone
