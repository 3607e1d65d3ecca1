"""An input as the fit takes it: its mean over each scan where the records hold one
(history stored faster than the scan); else a written MV held, and a DV sampled
(measured at the scan, not written), aligned so its deadtime is unbiased, the deadtime's
interval widened by what the samples leave unknown — when, within its scan, each change
of it happened."""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pandas as pd

from agent.identify import FitResult
from agent.records import held_column

__all__ = [
    "TIMING_SD_PER_SCAN",
    "fitted_input",
    "input_column",
    "input_record",
    "with_sampling_time",
]

#: The standard deviation of a change's time within its scan, in scans: uniform over
#: the scan, ``1/√12``.
TIMING_SD_PER_SCAN = 1.0 / math.sqrt(12.0)

_Z_95 = 1.959963984540054  # the normal distribution's 97.5 % quantile


def input_record(
    column: pd.Series, sampled: bool, segments: Sequence[tuple[int, int]]
) -> npt.NDArray[np.float64]:
    """An input as the fit takes it: one value per scan, held over the scan's interval.

    An MV the run writes *is* held: its row is the value in force over ``[t_k, t_k+1)``
    (a write sent inside the interval is taken as the interval's mean before this,
    :func:`agent.run.fits.landing.held_over`).
    A DV is *sampled*: its row is what the instrument showed at ``t_k``, and holding that
    forward puts every change up to a scan late (half a scan on average: a zero-order
    hold's delay), so its deadtime would come out short by as much. A sampled DV is
    taken as the mean of its samples at either end of each interval (the interval's
    mean of the line through them), so a change seen between two samples is placed
    between them; the last row of each segment, with no sample after it in the
    segment, is its own value.

    Parameters
    ----------
    column
        The input's record, its units, one row per scan.
    sampled
        ``True`` for a DV (measured, not written).
    segments
        The fit's rows ``[start, stop)``.
    """
    x = column.to_numpy(dtype=float)
    if not sampled:
        return x
    out = x.copy()
    for a, b in segments:
        here, after = x[a : b - 1], x[a + 1 : b]
        out[a : b - 1] = np.where(np.isfinite(after), 0.5 * (here + after), here)
    return out


def input_column(df: pd.DataFrame, u: str) -> str:
    """The column of ``df`` an input is fitted from: its mean over each scan where the
    records hold one (:func:`~agent.records.held_column`: history stored faster than the
    scan, :class:`~agent.records.HeldMeans`), else its own."""
    held = held_column(u)
    return held if held in df else u


def fitted_input(
    df: pd.DataFrame, u: str, dv: bool, segments: Sequence[tuple[int, int]]
) -> npt.NDArray[np.float64]:
    """An input as the fit takes it: its mean over each scan where the records hold one
    (:func:`input_column`), else its column as :func:`input_record` takes it (``dv``: a
    DV, sampled).

    Parameters
    ----------
    df
        The records, one row per scan.
    u
        The input's tag.
    dv
        ``True`` for a DV.
    segments
        The fit's rows ``[start, stop)``.
    """
    taken = input_column(df, u)
    if taken != u:
        out: npt.NDArray[np.float64] = df[taken].to_numpy(dtype=float)
        return out
    return input_record(df[u], dv, segments)


def with_sampling_time(result: FitResult, sampled: Collection[str], scan_s: float) -> FitResult:
    """Each sampled input's deadtime interval widened by its changes' unknown timing.

    A change seen between two samples happened anywhere in that scan; the alignment of
    :func:`input_record` places it mid-scan, so the deadtime fitted is off by up to half
    a scan either way, unbiased over many changes but not known from one record (it
    trades one for one with the deadtime). That error, ``scan_s/√12`` standard
    deviation for one change (the most a few steps leave), is added in quadrature to
    each side of the interval; its standard error likewise. The fitted deadtime itself
    is unchanged.

    Parameters
    ----------
    result
        The fit.
    sampled
        The inputs measured at the scan (the run's DVs).
    scan_s
        The scan interval, s.
    """
    timing = TIMING_SD_PER_SCAN * scan_s
    paths = []
    for p in result.paths:
        if p.mv not in sampled or "deadtime_s" not in p.ci95:
            paths.append(p)
            continue
        theta = p.model.deadtime_s
        lo, hi = p.ci95["deadtime_s"]
        reach = _Z_95 * timing
        ci = dict(p.ci95)
        ci["deadtime_s"] = (
            max(theta - math.hypot(theta - lo, reach), 0.0),
            theta + math.hypot(hi - theta, reach),
        )
        stderr = {**p.stderr, "deadtime_s": math.hypot(p.stderr["deadtime_s"], timing)}
        paths.append(replace(p, ci95=ci, stderr=stderr))
    return replace(result, paths=tuple(paths))
