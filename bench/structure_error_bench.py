"""The grade's structure-error check: what it catches, what it costs.

Run: ``python -m bench.structure_error_bench [--seeds 10]`` (prints a Markdown table;
about a minute on two cores).

A closed loop (PI, KC 0.35, TI 200 s, scan 6 s, SP steps of the shipped closed-loop plan's
kind, noise 0.25) around the heater's TIC-101 with the O2 trim in AUTO — a lead-lag on the
first order (K 1.6, θ 267 s, lags 186 s and 60 s, lead 75 s) — and around a true first
order (K 1.6, θ 267 s, τ 186 s). Each record is fitted with the structure chosen freely,
with the check (:func:`agent.identify.choice.richer_checked`) and without it; "off K" is
the largest distance of the chosen model's step response from the true one, in % of K.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import agent.identify.estimate as estimate
from agent.identify import FitResult, ProcessModel, fit
from agent.identify.band import unit_steps
from agent.identify.choice import richer_checked
from agent.identify.results import StructureChoice
from tests.identify.signals import closed_loop_pi
from tests.identify.test_structure_error import SP_STEPS, TS

CASES = {
    "lead-lag (O2 trim in AUTO)": ProcessModel("sopdt", 1.6, 267.0, 186.0, 60.0, 75.0),
    "first order": ProcessModel("fopdt", 1.6, 267.0, 186.0),
}


def _record(true: ProcessModel, seed: int) -> tuple[np.ndarray, np.ndarray]:
    sp = np.zeros(3000)
    for at, value in SP_STEPS:
        sp[at:] = value
    noise = np.random.default_rng(seed).normal(0.0, 0.25, sp.size)
    return closed_loop_pi(true, sp, TS, kc=0.35, ti_s=200.0, noise=noise)


def _timed(pv: np.ndarray, op: np.ndarray, check: bool) -> tuple[FitResult, float, float]:
    """The fit, its wall time and the check's own, s."""
    spent: list[float] = []

    def timed(result: FitResult, choice: StructureChoice | None, *record: Any) -> FitResult:
        t0 = time.perf_counter()
        out = richer_checked(result, choice, *record) if check else result
        spent.append(time.perf_counter() - t0)
        return out

    with mock.patch.object(estimate, "richer_checked", timed):
        t0 = time.perf_counter()
        result = fit(pv, {"op": op}, TS)
        return result, time.perf_counter() - t0, sum(spent)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    seeds = range(1, ap.parse_args().seeds + 1)
    times = TS * np.arange(1, 400, dtype=float)
    print(
        "| process | seeds | chosen | A without the check | A with it | structure-error "
        "| off K, % (mean) | fit s without (median) | fit s with | the check, ms (mean, max) |"
    )
    print("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for label, true in CASES.items():
        truth = unit_steps([true], times)[0]
        rows = []
        for seed in seeds:
            pv, op = _record(true, seed)
            off, t_off, _ = _timed(pv, op, check=False)
            on, t_on, t_check = _timed(pv, op, check=True)
            p_off, p_on = off.paths[0], on.paths[0]
            apart = np.max(np.abs(unit_steps([p_on.model], times)[0] - truth)) / true.gain
            flagged = any(w.code == "structure-error" for w in p_on.warnings)
            row = (p_on.model.type, p_off.grade, p_on.grade, flagged, apart, t_off, t_on, t_check)
            rows.append(row)
        kinds = "/".join(sorted({r[0] for r in rows}))
        print(
            f"| {label} | {len(rows)} | {kinds} | {sum(r[1] == 'A' for r in rows)} "
            f"| {sum(r[2] == 'A' for r in rows)} | {sum(r[3] for r in rows)} "
            f"| {100 * statistics.mean(r[4] for r in rows):.1f} "
            f"| {statistics.median(r[5] for r in rows):.2f} "
            f"| {statistics.median(r[6] for r in rows):.2f} "
            f"| {1000 * statistics.mean(r[7] for r in rows):.1f}, "
            f"{1000 * max(r[7] for r in rows):.1f} |"
        )


if __name__ == "__main__":
    main()
