"""Online identification: the data so far refitted while a test runs.

The refit is the fit a complete test gets (:func:`agent.run.fits.fitting.fit_plan`) on the
rows of ``data.csv`` recorded before a given plant instant, warm-started from the
previous refit (structures kept, no deadtime scan), judged against the plan's
``stop_when`` by :func:`agent.run.fits.fitting.plan_status` (with ``count_return``, as the
record the test will leave once its MVs are back and the plant has settled); a verdict
that the target is met is confirmed by a cold fit of the same rows. The run calls
:func:`judge` in a worker thread every refit interval of plant time
(``Plan.refit_interval_s``).
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import pandas as pd

from agent.errors import DataFileError
from agent.plan import Plan
from agent.run.fits.fitting import PlanFit, fit_plan, plan_status
from agent.run.fits.sufficiency import Sufficiency

__all__ = ["Refit", "fit_so_far", "judge"]


def fit_so_far(
    plan: Plan,
    data: bytes,
    meta: dict[str, Any],
    before: datetime,
    warm: PlanFit | None = None,
) -> PlanFit:
    """The fit of a running test's data recorded before ``before``.

    Parameters
    ----------
    plan
        The plan.
    data
        ``data.csv`` as it stands (whole rows: the recorder writes them in the event
        loop, where this snapshot is taken).
    meta
        ``tags.json``.
    before
        Only rows stamped before this plant instant are taken (a row with MVs is
        written a scan late, so the caller takes an instant every row before which is
        on disk: the same rows whatever the tasks' order, so a lockstep run is the same
        every time).
    warm
        The previous refit: each output's fit starts from it (its structure kept, no
        deadtime scan), where its MVs are the same.

    Raises
    ------
    DataFileError
        When nothing can be fitted yet (no MV moved, too few rows).
    """
    df = pd.read_csv(io.BytesIO(data))
    df["time"] = pd.to_datetime(df["time"], utc=True)
    df = df[df["time"] < pd.Timestamp(before)].reset_index(drop=True)
    if df.empty:
        raise DataFileError("data.csv", "", 0, "no rows recorded yet")
    run = {"id": "online", "state": "RUNNING"}
    starts = {r.pv: r for r in warm.results} if warm is not None else None
    return fit_plan(plan, df, meta, source="the data so far", run=run, warm=starts)


@dataclass(frozen=True)
class Refit:
    """One refit of the data so far: its verdict, and the fit the next one starts from.

    Attributes
    ----------
    verdict
        Whether the target is met.
    fitted
        The fit (``None`` when nothing could be fitted yet).
    warm
        Whether it was warm-started (a sufficient verdict never is: it is confirmed by
        a cold fit of the same rows).
    """

    verdict: Sufficiency
    fitted: PlanFit | None
    warm: bool


def judge(
    plan: Plan,
    data: bytes,
    meta: dict[str, Any],
    before: datetime,
    *,
    planned_s: float,
    periods_s: Mapping[str, float],
    warm: PlanFit | None = None,
) -> Refit:
    """Refit the data so far and judge it against the plan's ``stop_when`` (what the run
    does every refit interval; run in a worker thread).

    A warm-started refit (from ``warm``) keeps the structures and skips the deadtime
    scan; when it says the target is met, the same rows are fitted again cold (the
    structure search and the scan, as the final fit does) and that fit's verdict is the
    one returned: a test never ends on a fit that did not look for another structure or
    a competing deadtime.

    Parameters
    ----------
    plan, data, meta, before
        As for :func:`fit_so_far`.
    planned_s
        The test's planned length from its first move, s.
    periods_s
        ``{MV node: one period of its signal, s}``.
    warm
        The previous refit's fit.

    Returns
    -------
    Refit
        Not sufficient, with why, when nothing can be fitted yet.
    """

    def verdict_of(fitted: PlanFit) -> Sufficiency:
        return plan_status(
            plan,
            fitted,
            planned_s=planned_s,
            periods_s=periods_s,
            data_until=before,
            running=True,
        )

    try:
        fitted = fit_so_far(plan, data, meta, before, warm)
    except DataFileError as exc:
        nothing = Sufficiency(before, 0.0, (), False, f"nothing to fit yet ({exc.reason})")
        return Refit(nothing, None, False)
    verdict = verdict_of(fitted)
    if warm is None or not verdict.sufficient:
        return Refit(verdict, fitted, warm is not None)
    cold = fit_so_far(plan, data, meta, before)
    return Refit(verdict_of(cold), cold, False)
