"""Identification figures: Monte Carlo against the Cramér-Rao bound, textbook and ARX
comparisons, and fit times.

Run: ``python -m bench.identify_bench [--runs 200]`` (prints Markdown tables; about two
minutes on two cores). SIPPY (``pip install sippy-unipi``) is used when it is installed.

The process is the fired heater's TIC-101 (K = 2 °C/%, θ = 267 s, τ = 186 s, scan 6 s),
four hours of data. Noise is white and Gaussian with standard deviation one tenth of the
standard deviation of the noise-free PV response (SNR 10, as amplitude ratio).

The Cramér-Rao bound is for the same estimation problem: σ² (JᵀJ)⁻¹ with J the
derivative of the noise-free output with respect to K, θ, τ and the nuisance parameters
the fit also estimates (bias, initial state).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent.identify import ProcessModel, fit
from agent.identify.crb import cramer_rao
from agent.identify.textbook import METHODS, textbook
from tests.identify.signals import prbs, steps

FloatArray = npt.NDArray[np.float64]
TS = 6.0
N = 2400
TRUE = ProcessModel("fopdt", 2.0, 267.0, 186.0)
NAMES = ("gain", "deadtime_s", "lag_s")


def designs() -> dict[str, FloatArray]:
    return {
        "PRBS (6 bits, 48 s switching)": prbs(N, 8, 5.0, nbits=6),
        "single step at 10 min": steps(N, 100, 5.0),
    }


def sippy_arx(y: FloatArray, u: FloatArray) -> ProcessModel | None:
    """SIPPY's ARX(1, 2, d) with d chosen by AIC, read as a FOPDT."""
    try:
        from sippy_unipi import system_identification
    except ImportError:
        return None
    with contextlib.redirect_stdout(io.StringIO()):  # SIPPY prints its chosen orders
        m = system_identification(
            y, u, "ARX", IC="AIC", na_ord=[1, 1], nb_ord=[2, 2], delays=[0, 100], tsample=TS
        )
    b = np.asarray(m.NUMERATOR, dtype=float).ravel()
    a = -float(np.asarray(m.DENOMINATOR, dtype=float).ravel()[1])
    nz = np.flatnonzero(b)
    d = int(nz[0]) - 1
    b1, b2 = float(b[nz[0]]), float(b[nz[0] + 1]) if nz[0] + 1 < len(b) else 0.0
    if not 0.0 < a < 1.0:
        return ProcessModel("fopdt", (b1 + b2) / (1 - a), d * TS, float("nan"))
    tau = -TS / math.log(a)
    f = b1 / (b1 + b2) if b1 + b2 else 1.0
    inner = 1.0 - f * (1.0 - a)
    eps = min(max(TS + tau * math.log(inner), 0.0), TS) if 0.0 < inner < 1.0 else 0.0
    return ProcessModel("fopdt", (b1 + b2) / (1.0 - a), d * TS + eps, tau)


def monte_carlo(runs: int) -> None:
    print(f"## 1. Monte Carlo, {runs} seeded runs, SNR 10: RMSE / sqrt(CRB)\n")
    print("| design | K | θ | τ | mean K | mean θ (s) | mean τ (s) | s per fit |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name, u in designs().items():
        clean = TRUE.simulate(u, TS)
        sigma = float(np.std(clean)) / 10.0
        b = cramer_rao(TRUE, u, TS, sigma)
        bound = np.array([b.gain, b.deadtime_s, b.lag_s]) ** 2
        est = np.zeros((runs, 3))
        t0 = time.perf_counter()
        for r in range(runs):
            y = 350.0 + clean + np.random.default_rng(1000 + r).normal(0.0, sigma, N)
            m = fit(y, {"mv": 50.0 + u}, TS, model="fopdt").paths[0].model
            est[r] = (m.gain, m.deadtime_s, m.lag_s)
        per_fit = (time.perf_counter() - t0) / runs
        truth = np.array([TRUE.gain, TRUE.deadtime_s, TRUE.lag_s])
        rmse = np.sqrt(np.mean((est - truth) ** 2, axis=0))
        ratio = rmse / np.sqrt(bound)
        mean = est.mean(axis=0)
        print(
            f"| {name} | {ratio[0]:.3f} | {ratio[1]:.3f} | {ratio[2]:.3f} | {mean[0]:.4f} | "
            f"{mean[1]:.1f} | {mean[2]:.1f} | {per_fit:.3f} |"
        )
    print()


def _textbook(method: str) -> Callable[[FloatArray, FloatArray], ProcessModel]:
    def run(y: FloatArray, u: FloatArray) -> ProcessModel:
        return textbook(method, y, u, TS).paths[0].model  # type: ignore[arg-type]  # a METHODS key

    return run


def comparison(runs: int) -> None:
    u = steps(N, 100, 5.0)
    clean = TRUE.simulate(u, TS)
    sigma = float(np.std(clean)) / 10.0
    methods: dict[str, Callable[[FloatArray, FloatArray], ProcessModel | None]] = {
        "stepagent output-error": lambda y, uu: (
            fit(y, {"mv": uu}, TS, model="fopdt").paths[0].model
        ),
    }
    for m in sorted(METHODS):
        methods[f"textbook: {m}"] = _textbook(m)
    methods["SIPPY ARX(1,2,d), AIC"] = sippy_arx
    print(f"## 2. Single step, SNR 10, {runs} runs: mean |relative error| %\n")
    print("| method | K | θ | τ | θ/τ |")
    print("| --- | ---: | ---: | ---: | ---: |")
    truth = np.array([TRUE.gain, TRUE.deadtime_s, TRUE.lag_s, TRUE.deadtime_s / TRUE.lag_s])
    for name, method in methods.items():
        errs = []
        for r in range(runs):
            y = 350.0 + clean + np.random.default_rng(2000 + r).normal(0.0, sigma, N)
            model = method(y, 50.0 + u)
            if model is None:
                break
            got = np.array(
                [model.gain, model.deadtime_s, model.lag_s, model.deadtime_s / model.lag_s]
            )
            errs.append(np.abs(got - truth) / np.abs(truth) * 100.0)
        if not errs:
            print(f"| {name} | not installed | | | |")
            continue
        e = np.nanmean(np.array(errs), axis=0)
        print(f"| {name} | {e[0]:.2f} | {e[1]:.2f} | {e[2]:.2f} | {e[3]:.2f} |")
    print()


def timings() -> None:
    print("## 3. Fit time (median of 5; FOPDT unless stated)\n")
    print("| case | samples | wall time |")
    print("| --- | ---: | ---: |")
    rng = np.random.default_rng(0)
    cases: list[tuple[str, int, Callable[[], object]]] = []
    for n in (250, 10_000, 100_000):
        u = prbs(n, 8, 1.0, nbits=9)
        y = TRUE.simulate(u, TS)
        y = y + rng.normal(0.0, float(np.std(y)) / 10.0, n)
        cases.append(("FOPDT, PRBS", n, functools.partial(fit, y, {"mv": u}, TS, model="fopdt")))
    n = 20_000
    us = {f"mv{i}": prbs(n, 5 + 2 * i, 1.0, nbits=9, lead_in=20 + 37 * i) for i in range(4)}
    models = [ProcessModel("fopdt", 1.0 + i, 60.0 * (i + 1), 100.0 + 50 * i) for i in range(4)]
    y4 = sum((m.simulate(u, TS) for m, u in zip(models, us.values(), strict=True)), np.zeros(n))
    y4 = y4 + rng.normal(0.0, float(np.std(y4)) / 10.0, n)
    cases.append(("MISO, 4 MVs, FOPDT each", n, lambda: fit(y4, us, TS, model="fopdt")))
    for label, n_samples, run in cases:
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            run()
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        shown = f"{med * 1000:.0f} ms" if med < 1 else f"{med:.2f} s"
        print(f"| {label} | {n_samples:,} | {shown} |")
    print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("--runs", type=int, default=200)
    args = parser.parse_args()
    monte_carlo(args.runs)
    comparison(args.runs)
    timings()


if __name__ == "__main__":
    main()
