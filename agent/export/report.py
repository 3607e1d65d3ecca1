"""The run's report: PNG trends of MV and PV (and SP) with the fitted model, the
residuals and their autocorrelation, the step responses with their 95 % bands, and a
one-screen text summary."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from agent.identify import FitResult
from agent.identify.band import step_band
from agent.identify.quality import residual_acf
from agent.identify.report import summary

__all__ = ["ReportRecords", "report_figure", "summary_text", "write_report"]


@dataclass(frozen=True)
class ReportRecords:
    """The records a report draws beside the fits.

    Attributes
    ----------
    time_s
        Sample times of the fitted records, s from the start.
    pvs, mvs
        The fitted records by name (PV units, MV units).
    sps
        ``{PV: its loop's SP record}`` for the PVs whose SP was moved (closed loop).
    left_out
        ``(start_s, end_s, why)`` of the slices of the records not fitted, shaded on the
        data panels.
    """

    time_s: npt.ArrayLike
    pvs: Mapping[str, npt.ArrayLike]
    mvs: Mapping[str, npt.ArrayLike]
    sps: Mapping[str, npt.ArrayLike] | None = None
    left_out: Sequence[tuple[float, float, str]] = ()


def write_report(
    path: Path,
    results: Sequence[FitResult],
    time_s: npt.ArrayLike,
    pvs: Mapping[str, npt.ArrayLike],
    mvs: Mapping[str, npt.ArrayLike],
    title: str,
    sps: Mapping[str, npt.ArrayLike] | None = None,
    left_out: Sequence[tuple[float, float, str]] = (),
) -> Path:
    """Draw the report PNG (:func:`report_figure`) and save it.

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
    sps
        ``{PV: its loop's SP record}`` for the PVs whose SP was moved (closed loop).
    left_out
        ``(start_s, end_s, why)`` of the slices of the records not fitted, shaded on the
        data panels.

    Returns
    -------
    Path
        ``path``.
    """
    import matplotlib.pyplot as plt

    fig = report_figure(results, ReportRecords(time_s, pvs, mvs, sps, left_out), title)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def report_figure(results: Sequence[FitResult], records: ReportRecords, title: str) -> Any:
    """The report's figure: one row per CV — data and model (with the SP of a loop whose
    SP was moved), residuals, their autocorrelation, and each path's step response with
    its 95 % band (and a near-equal alternative, dashed). Legends sit below their panels,
    never on the data.

    The model is drawn only where the fit weighed the PV: on rows the fit ignored (a PV
    still answering moves before its segment, a bad value) its initial state is free and
    its output means nothing, so it is left out there (the rows shaded) and the axes
    follow the data. Each input has its own axis on the right: inputs of unlike units
    never share a scale.

    Parameters
    ----------
    results
        One fit per CV.
    records
        The records fitted, and what of them was not.
    title
        Heading of the figure.

    Returns
    -------
    matplotlib.figure.Figure
        The figure, not yet saved (the caller closes it).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(records.time_s, dtype=float) / 60.0
    pvs, mvs, sps = records.pvs, records.mvs, records.sps
    rows = max(len(results), 1)
    inputs = max((len(r.paths) for r in results), default=1)
    fig, axes = plt.subplots(
        rows,
        4,
        figsize=(19 + 0.8 * (inputs - 1), 4.0 * rows),
        squeeze=False,
        width_ratios=[3, 2, 1.3, 2],
    )
    for ax_row, r in zip(axes, results, strict=False):
        y = np.asarray(pvs[r.pv], dtype=float)
        u = [np.asarray(mvs[p.mv], dtype=float) for p in r.paths]
        # The fit's own output where it has one (each segment's bias and initial state in
        # it, as the residuals are); else the model run from the operating point.
        fitted = r.fitted is not None and bool(r.segments)
        y_hat = r.output(len(y)) if fitted else r.simulate(u)
        ignored = _ignored(r, len(y))
        y_hat = np.where(ignored, np.nan, y_hat)
        sp = None if sps is None or r.pv not in sps else np.asarray(sps[r.pv], dtype=float)
        _data_panel(ax_row[0], r, t, (y, y_hat, sp), u, (records.left_out, ignored))
        # The residuals the fit weighed: NaN where the PV was not fitted (and not drawn).
        resid = r.residuals(y) if fitted else np.where(ignored, np.nan, y - y_hat)
        _residual_panels(ax_row[1], ax_row[2], r, t, resid)
        _step_panel(ax_row[3], r)
        for a in ax_row:
            a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _ignored(r: FitResult, n: int) -> npt.NDArray[np.bool_]:
    """One flag per row of the records: the fit did not weigh the PV there."""
    if r.ignored is None or len(r.ignored) != n:
        return np.zeros(n, dtype=bool)
    return np.asarray(r.ignored, dtype=bool)


def _runs(flags: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    """The rows ``[start, stop)`` of each run of set flags."""
    edges = np.diff(np.r_[0, flags.astype(np.int8), 0])
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


#: Legends sit below their panels, never on the data.
_BELOW: dict[str, Any] = {
    "loc": "upper center",
    "bbox_to_anchor": (0.5, -0.2),
    "fontsize": 7,
    "frameon": False,
}


def _data_panel(
    ax: Any,
    r: FitResult,
    t: npt.NDArray[np.float64],
    curves: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64] | None],
    u: Sequence[npt.NDArray[np.float64]],
    unfitted: tuple[Sequence[tuple[float, float, str]], npt.NDArray[np.bool_]],
) -> None:
    """The PV measured, the model and the SP (``curves``), each input on its own
    right-hand axis, the slices not fitted and the rows the fit ignored shaded."""
    y, y_hat, sp = curves
    left_out, ignored = unfitted
    spans: dict[str, Any] = {}  # one legend entry per reason
    for a, b, why in left_out:
        patch = ax.axvspan(a / 60.0, b / 60.0, color="0.88", lw=0)
        spans.setdefault(f"not fitted: {why}", patch)
    step = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    for a, b in _runs(ignored):  # rows the fit did not weigh: the model is not drawn
        end = t[b] if b < t.size else t[-1] + step
        patch = ax.axvspan(t[a], end, color="C1", alpha=0.12, lw=0)
        spans.setdefault("ignored by the fit (model not drawn)", patch)
    lines = ax.plot(t, y, lw=0.8, label=f"{r.pv} measured")
    lines += ax.plot(t, y_hat, lw=1.2, label="model")
    if sp is not None:
        lines += ax.plot(t, sp, lw=1.0, ls="--", label="SP")
    ax.set_ylabel(r.pv)
    ax.set_xlabel("time (min)")
    for i, (p, ui) in enumerate(zip(r.paths, u, strict=True)):
        shade = ("0.5", "C4", "C5", "C6", "C7")[i % 5]  # inputs apart from PV and model
        twin = ax.twinx()
        if i:  # each further input's axis set off to the right of the one before
            twin.spines["right"].set_position(("axes", 1.0 + 0.16 * i))
        lines += twin.step(t, ui, where="post", lw=0.8, color=shade, alpha=0.8, label=p.mv)
        twin.set_ylabel(p.mv, color=shade)
        twin.tick_params(axis="y", colors=shade)
    handles = [*lines, *spans.values()]
    labels = [ln.get_label() for ln in lines] + list(spans)
    ax.legend(handles, labels, ncol=4, **_BELOW)
    ax.set_title(f"{r.pv}: data and model")


def _residual_panels(
    ax: Any, ax_acf: Any, r: FitResult, t: npt.NDArray[np.float64], resid: npt.NDArray[np.float64]
) -> None:
    """The residuals over time, and their autocorrelation against a white bound."""
    ax.plot(t, resid, lw=0.6)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_title(f"residuals (noise sd {r.metrics.noise_sd:.3g})")
    ax.set_xlabel("time (min)")
    lags = np.arange(1, 26)
    weighed = resid[np.isfinite(resid)]
    acf = residual_acf(weighed, len(lags))
    bound = 1.96 / np.sqrt(max(len(weighed), 1))
    ax_acf.bar(lags, acf, width=0.7, color="0.4")
    ax_acf.axhspan(-bound, bound, color="C0", alpha=0.15, label="95 % if white")
    ax_acf.set_title(f"residual ACF (white p {r.metrics.residual_white_p:.2g})")
    ax_acf.set_xlabel("lag (scans)")
    ax_acf.legend(**_BELOW)


def _step_panel(ax: Any, r: FitResult) -> None:
    """Each path's unit step response with its 95 % band, a near-equal alternative
    dashed, and the FOPDT beside a chosen higher structure."""
    for i, p in enumerate(r.paths):
        band = step_band(p, r.ts)
        tm = band.time_s / 60.0
        color = f"C{i}"
        ax.fill_between(tm, band.low, band.high, color=color, alpha=0.2)
        open_gain = not all(np.isfinite(p.ci95["gain"]))
        ax.plot(
            tm,
            band.nominal,
            color=color,
            label=f"{p.mv} ({p.model.type}, grade {p.grade}"
            + ("; steady-state gain undetermined)" if open_gain else ")"),
        )
        if p.alternative is not None:
            alt = p.alternative.step_response(r.ts, band.time_s[-1])
            ax.plot(
                tm,
                alt.coefficients[: tm.size],
                color=color,
                ls="--",
                lw=0.9,
                label=f"{p.mv}: near-equal alternative, deadtime "
                f"{p.alternative.deadtime_s / 60:.3g} min",
            )
    choice = r.choice
    if choice is not None and choice.chosen != "fopdt" and "fopdt" in choice.candidates:
        fopdt = choice.candidates["fopdt"]  # what the structure changes, beside it
        alt = fopdt.step_response(r.ts, max(fopdt.settling_time_s(), r.ts))
        ta = np.arange(1, len(alt.coefficients) + 1) * r.ts / 60.0
        ax.plot(
            ta,
            alt.coefficients,
            color="0.3",
            ls=":",
            lw=1.0,
            label=f"FOPDT alternative (BIC {choice.bic['fopdt']:.0f} against "
            f"{choice.bic[choice.chosen]:.0f})",
        )
    ax.set_title("unit step response, 95 % band")
    ax.set_xlabel("time (min)")
    ax.legend(**_BELOW)


def summary_text(run: Mapping[str, Any], results: Sequence[FitResult]) -> str:
    """One screen: the run, then each model with its intervals, grade and warnings."""
    head = [
        f"run {run.get('id', '')}: {run.get('plan', '')}",
        f"  {run.get('start', '')} .. {run.get('end', '')}, scan {run.get('scan_s', 0):g} s, "
        f"{run.get('samples', 0)} samples",
    ]
    segments = run.get("segments") or []
    unused = run.get("unused") or []
    if len(segments) > 1 or unused:
        left = "; ".join(f"{u['rows']} scans {u['reason']}" for u in unused)
        head.append(
            f"  fitted in {len(segments)} segment(s)" + (f"; not used: {left}" if left else "")
        )
    stop = run.get("stop_when")
    if stop:
        how = {
            "sufficient": "ended early: the models were good enough",
            "planned_end": "ran to its planned end",
            "extended_end": "ran to the end of its extension",
        }.get(str(run.get("ended")), "did not end on its own (aborted or stopped)")
        met = "met" if stop["met"] else "NOT met"
        head.append(f"  the test {how}; the target is {met} on the whole test: {stop['reason']}")
    body = [summary(r, "min") for r in results]
    return "\n".join(head + body) + "\n"
