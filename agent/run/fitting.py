"""At the end of a test: each CV fitted against the moved MVs, and the exports written.

The model is always PV against OP: in a closed-loop test (SP moved) the loop's recorded OP
is the input, never the SP. The records are the longest stretch of the run with every
needed value good (gaps and bad quality are not interpolated).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from agent.errors import DataFileError
from agent.export import models_document, summary_text, write_report, write_step_responses
from agent.identify import FitResult, IdentificationError, fit
from agent.identify.models import ModelType
from agent.run.recorder import Recorder
from agent.run.rundir import RunDir

__all__ = ["fit_run"]


def _longest_good(df: pd.DataFrame, columns: list[str]) -> pd.DataFrame:
    ok = np.all(np.isfinite(df[columns].to_numpy(dtype=float)), axis=1)
    best, best_len, start = (0, 0), 0, None
    for i, good in enumerate([*ok, False]):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start > best_len:
                best, best_len = (start, i), i - start
            start = None
    return df.iloc[best[0] : best[1]].reset_index(drop=True)


def fit_run(rd: RunDir, model: ModelType | str = "auto") -> dict[str, Any]:
    """Fit a run directory's data and write ``models.json``, ``step_responses.csv``,
    ``report.png`` and ``summary.txt`` into it.

    Parameters
    ----------
    rd
        The run directory.
    model
        ``auto`` (structure chosen per CV) or one structure for every path.

    Returns
    -------
    dict
        The ``models.json`` document.

    Raises
    ------
    DataFileError
        When the directory has no usable data, or no MV moved.
    """
    plan = rd.plan()
    if not rd.data.is_file():
        raise DataFileError(str(rd.data), "", None, "no recorded data in this run directory")
    df = Recorder.read(rd.data)
    meta: dict[str, Any] = rd.read_json("tags.json") if (rd.path / "tags.json").is_file() else {}
    inputs = [f"{mv.tag}.OP" for mv in plan.mvs]
    moved = [c for c in inputs if c in df and df[c].dropna().nunique() > 1]
    if not moved:
        raise DataFileError(str(rd.data), "", inputs, "no MV moved during the recorded test")
    cvs = [cv.tag for cv in plan.cvs if cv.tag in df]
    good = _longest_good(df, moved + cvs)
    if len(good) < 20:
        raise DataFileError(str(rd.data), "", len(good), "too few good consecutive samples to fit")
    ranges = {t: tuple(meta[t]["eu_range"]) for t in moved + cvs if meta.get(t, {}).get("eu_range")}
    results: list[FitResult] = []
    for cv in cvs:
        try:
            results.append(
                fit(
                    good[cv].to_numpy(dtype=float),
                    {mv: good[mv].to_numpy(dtype=float) for mv in moved},
                    plan.scan_s,
                    model=model,  # type: ignore[arg-type]  # a name; fit validates it
                    pv=cv,
                    ranges=ranges,
                )
            )
        except IdentificationError as exc:
            raise DataFileError(str(rd.data), "", cv, str(exc)) from None
    t_s = (good["time"] - good["time"].iloc[0]).dt.total_seconds().to_numpy()
    run = {
        "id": rd.path.name,
        "plan": plan.name,
        "scan_s": plan.scan_s,
        "start": good["time"].iloc[0].isoformat(),
        "end": good["time"].iloc[-1].isoformat(),
        "samples": len(good),
        "inputs": moved,
    }
    doc = models_document(run, results)
    rd.write_json("models.json", doc)
    write_step_responses(rd.path / "step_responses.csv", results, plan.scan_s)
    write_report(
        rd.path / "report.png",
        results,
        t_s,
        {cv: good[cv].to_numpy(dtype=float) for cv in cvs},
        {mv: good[mv].to_numpy(dtype=float) for mv in moved},
        f"{plan.name} — {rd.path.name}",
    )
    (rd.path / "summary.txt").write_text(summary_text(run, results), encoding="utf-8")
    return doc
