"""The run's report: PNG trends of MV and PV with the fitted model, the residuals and the
step responses, and a one-screen text summary."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from agent.identify import FitResult
from agent.identify.report import summary

__all__ = ["summary_text", "write_report"]


def write_report(
    path: Path,
    results: Sequence[FitResult],
    time_s: npt.ArrayLike,
    pvs: Mapping[str, npt.ArrayLike],
    mvs: Mapping[str, npt.ArrayLike],
    title: str,
) -> Path:
    """Draw the report PNG: one row per CV — data and model, residuals, step responses.

    Parameters
    ----------
    path
        The PNG file.
    results
        One fit per CV.
    time_s
        Sample times of the fitted records, s from the start.
    pvs, mvs
        The fitted records by name (PV units, MV units).
    title
        Heading of the figure.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(time_s, dtype=float) / 60.0
    rows = max(len(results), 1)
    fig, axes = plt.subplots(rows, 3, figsize=(15, 3.4 * rows), squeeze=False)
    for ax_row, r in zip(axes, results, strict=False):
        y = np.asarray(pvs[r.pv], dtype=float)
        u = [np.asarray(mvs[p.mv], dtype=float) for p in r.paths]
        y_hat = r.simulate(u)
        ax = ax_row[0]
        ax.plot(t, y, lw=0.8, label=f"{r.pv} measured")
        ax.plot(t, y_hat, lw=1.2, label="model")
        ax.set_ylabel(r.pv)
        ax.set_xlabel("time (min)")
        twin = ax.twinx()
        for p, ui in zip(r.paths, u, strict=True):
            twin.step(t, ui, where="post", lw=0.8, color="0.5", label=p.mv)
        twin.set_ylabel(", ".join(p.mv for p in r.paths))
        ax.legend(loc="upper left", fontsize=8)
        ax.set_title(f"{r.pv}: data and model")
        ax_row[1].plot(t, y - y_hat, lw=0.6)
        ax_row[1].axhline(0.0, color="k", lw=0.5)
        ax_row[1].set_title(f"residuals (noise sd {r.metrics.noise_sd:.3g})")
        ax_row[1].set_xlabel("time (min)")
        for p in r.paths:
            sr = p.model.step_response(r.ts)
            ts = np.arange(1, len(sr.coefficients) + 1) * sr.interval_s / 60.0
            ax_row[2].plot(ts, sr.coefficients, label=f"{p.mv} ({p.model.type}, grade {p.grade})")
        ax_row[2].set_title("unit step response")
        ax_row[2].set_xlabel("time (min)")
        ax_row[2].legend(fontsize=8)
        for a in ax_row:
            a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def summary_text(run: Mapping[str, Any], results: Sequence[FitResult]) -> str:
    """One screen: the run, then each model with its intervals, grade and warnings."""
    head = [
        f"run {run.get('id', '')}: {run.get('plan', '')}",
        f"  {run.get('start', '')} .. {run.get('end', '')}, scan {run.get('scan_s', 0):g} s, "
        f"{run.get('samples', 0)} samples",
    ]
    body = [summary(r, "min") for r in results]
    return "\n".join(head + body) + "\n"
