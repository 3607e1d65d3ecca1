"""The run's report figure: the model drawn only where the fit weighed the PV, each
input on its own axis."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from agent.export import write_report
from agent.export.report import ReportRecords, report_figure
from agent.identify import FitResult, ProcessModel, fit

from ..identify.signals import prbs

TS = 6.0
N = 400
SKIP = 60  # rows the fit ignores at the start


def _records() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """A heater-like PV (degC) against an OP (%) and a feed (m3/h), seeded noise."""
    rng = np.random.default_rng(27)
    u = prbs(N, 8, 1.0, nbits=7)
    feed = 120.0 + np.repeat(rng.normal(0.0, 2.0, N // 40), 40)
    y = (
        350.0
        + ProcessModel("fopdt", 2.0, 60.0, 90.0).simulate(u, TS)
        + ProcessModel("fopdt", -0.5, 30.0, 60.0).simulate(feed - 120.0, TS)
        + rng.normal(0.0, 0.05, N)
    )
    return {"TIC-101.PV": y}, {"TIC-101.OP": 50.0 + u, "FI-102.PV": feed}


def _wild_fit() -> tuple[FitResult, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """A fit that ignored the first rows, its output there set wild (as an unconstrained
    initial state makes it: the O2 model at 977,609 % on a 0-10 % measurement)."""
    pvs, mvs = _records()
    ignore = np.zeros(N, dtype=bool)
    ignore[:SKIP] = True
    r = fit(pvs["TIC-101.PV"], mvs, TS, model="fopdt", pv="TIC-101.PV", ignore=ignore)
    assert r.fitted is not None
    assert r.segments == ((0, N),)
    wild = r.fitted.copy()
    wild[:SKIP] = 977_609.0 * np.linspace(1.0, 0.0, SKIP)
    return replace(r, fitted=wild), pvs, mvs


@contextmanager
def _figure() -> Iterator[tuple[Any, dict[str, np.ndarray], dict[str, np.ndarray]]]:
    """The report figure of the wild fit, with its records; closed after."""
    r, pvs, mvs = _wild_fit()
    fig = report_figure([r], ReportRecords(TS * np.arange(N, dtype=float), pvs, mvs), "report")
    try:
        yield fig, pvs, mvs
    finally:
        plt.close(fig)


def test_the_model_is_not_drawn_on_rows_the_fit_ignored() -> None:
    """The data panel's y-limits stay within the data's range; the ignored rows shaded."""
    with _figure() as (fig, pvs, _mvs):
        ax = fig.axes[0]
        y = pvs["TIC-101.PV"]
        lo, hi = ax.get_ylim()
        span = float(np.ptp(y))
        assert y.min() - 0.2 * span <= lo <= y.min()
        assert y.max() <= hi <= y.max() + 0.2 * span
        model = next(ln for ln in ax.get_lines() if ln.get_label() == "model")
        drawn = np.asarray(model.get_ydata(), dtype=float)
        assert np.isnan(drawn[:SKIP]).all()
        assert np.isfinite(drawn[SKIP:]).all()
        labels = ax.get_legend_handles_labels()[1] + [
            tx.get_text() for tx in ax.get_legend().get_texts()
        ]
        assert any("ignored by the fit" in label for label in labels)
        # The residual panel neither: NaN where ignored, so its scale is the noise's.
        resid_ax = fig.axes[1]
        assert max(abs(v) for v in resid_ax.get_ylim()) < 5.0


def test_each_input_has_its_own_axis() -> None:
    """An OP in % and a feed in m3/h are not drawn against one right-hand scale."""
    with _figure() as (fig, _pvs, mvs):
        data_ax = fig.axes[0]
        twins = [a for a in fig.axes if a is not data_ax and a.bbox.bounds == data_ax.bbox.bounds]
        drawn = {ln.get_label(): a for a in twins for ln in a.get_lines()}
        assert set(drawn) == {"TIC-101.OP", "FI-102.PV"}
        assert drawn["TIC-101.OP"] is not drawn["FI-102.PV"]
        for name, a in drawn.items():
            lo, hi = a.get_ylim()
            assert lo <= mvs[name].min()
            assert mvs[name].max() <= hi
            assert hi - lo < 3.0 * np.ptp(mvs[name])  # its own scale, not a shared one
            assert a.get_ylabel() == name


def test_write_report_saves_the_figure(tmp_path: Path) -> None:
    """``write_report`` keeps its signature and writes the PNG."""
    r, pvs, mvs = _wild_fit()
    out = write_report(tmp_path / "report.png", [r], TS * np.arange(N), pvs, mvs, "saved")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
