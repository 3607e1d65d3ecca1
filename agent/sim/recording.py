"""A simulated plant's tags recorded straight onto its scan grid, without OPC UA: weeks of
routine operation as a frame in seconds of computing (monitoring's tests and bench)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from agent.errors import SimulationError
from agent.records import held_column
from agent.sim.plant import Plant

__all__ = ["record_scans"]


def record_scans(
    plant: Plant,
    seconds: float,
    tags: Sequence[str],
    scan_s: float,
    *,
    held: Sequence[str] = (),
) -> pd.DataFrame:
    """Run ``plant`` for ``seconds`` and record ``tags`` every ``scan_s``.

    Parameters
    ----------
    plant
        The plant (it is advanced).
    seconds
        Plant time to run, s.
    tags
        Served tags (``TIC-101.PV``, ``TIC-101.MODE``, ...), their values as served (NaN
        while bad).
    scan_s
        The recording's scan, s (a whole number of the plant's steps).
    held
        Tags (OPs) also recorded as their mean over each scan's plant steps, in
        :func:`~agent.records.held_column` (``TIC-101.OP.held``): what the plant saw of
        them until the next scan, as a history read takes an OP stored each step (the
        last row's, its scan not run, NaN).

    Returns
    -------
    pandas.DataFrame
        A ``time`` column (UTC, the end of each scan) and one column per tag (and per
        ``held`` tag, its mean).

    Raises
    ------
    SimulationError
        A scan that is not a whole number of the plant's steps, or a tag it does not serve.
    """
    steps = scan_s / plant.dt_s
    if not (scan_s > 0 and abs(steps - round(steps)) < 1e-9):
        raise SimulationError(f"scan_s = {scan_s!r}: not a whole number of {plant.dt_s} s steps")
    rows = round(seconds / scan_s)
    out = np.empty((rows, len(tags)))
    means = np.full((rows, len(held)), np.nan)
    times = []
    for k in range(rows):
        if held:  # the scan's steps, each value in force over its step (row k-1's scan)
            seen = np.zeros(len(held))
            for _ in range(round(steps)):
                seen += [plant.value(t) if plant.is_good(t) else np.nan for t in held]
                plant.advance(plant.dt_s)
            if k:
                means[k - 1] = seen / round(steps)
        else:
            plant.advance(scan_s)
        times.append(plant.now)
        for j, tag in enumerate(tags):
            out[k, j] = plant.value(tag) if plant.is_good(tag) else np.nan
    frame = pd.DataFrame(out, columns=list(tags))
    for j, tag in enumerate(held):
        frame[held_column(tag)] = means[:, j]
    frame.insert(0, "time", pd.DatetimeIndex(times))
    return frame
