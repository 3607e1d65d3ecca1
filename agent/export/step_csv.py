"""Step-response coefficients as CSV, the way DMC-type MPC packages import them.

One row per coefficient interval: ``time_s``, then one column ``<PV>/<MV>`` per model with
the PV's response to a unit step in the MV (PV units per MV unit), from one interval
after the step to *that model's* settling time (its own coefficient count, as
``models.json`` gives it; the column is empty below it). The table is as long as the
slowest model.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

from agent.identify import FitResult

__all__ = ["write_step_responses"]


def write_step_responses(path: Path, results: Sequence[FitResult], interval_s: float) -> Path:
    """Write the unit-step responses of every model of ``results``.

    Parameters
    ----------
    path
        The CSV file.
    results
        Fits (one per CV).
    interval_s
        Coefficient interval, s (usually the scan, or the MPC's sample time).
    """
    paths = [(r.pv, p) for r in results for p in r.paths]
    columns = {f"{pv}/{p.mv}": p.model.step_response(interval_s).coefficients for pv, p in paths}
    n = max((len(c) for c in columns.values()), default=0)
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", *columns])
        for k in range(n):
            w.writerow(
                [f"{(k + 1) * interval_s:g}"]
                + [repr(c[k]) if k < len(c) else "" for c in columns.values()]
            )
    tmp.replace(path)
    return path
