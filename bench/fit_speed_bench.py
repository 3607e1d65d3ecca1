"""Fit speed against issue 28's targets: FOPDT and the automatic structure choice.

Run: ``python -m bench.fit_speed_bench [--repeats 3] [--sizes 250,10000,100000]
[--estimates FILE]`` (prints Markdown tables; about two minutes on two cores).

The case is issue 28's: random ±1 MV steps, each level held 20 scans (seeded), through
K = 2, θ = 4.5 s, τ = 8 s at a 1 s scan, and white Gaussian noise of standard deviation
0.05 on the PV. CPU time is ``time.process_time`` (best of the repeats: the figure the
load of other processes disturbs least), wall time their median. The targets: FOPDT
≤ 20 ms on 250 samples and ≤ 1 s on 100,000; ``model="auto"`` within 3× the FOPDT fit.

``--estimates FILE`` also writes each fit's estimates and 95 % intervals as JSON, so two
versions of the code can be compared (``--compare OLD.json`` prints the differences in
units of the interval's half-width).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent.identify import FitResult, fit
from agent.lti import first_order_response

FloatArray = npt.NDArray[np.float64]
TS = 1.0
GAIN, DEADTIME_S, LAG_S = 2.0, 4.5, 8.0
HOLD = 20
NOISE = 0.05
#: Targets, s: the FOPDT fit by record length; ``auto`` is held to 3× the FOPDT fit.
FOPDT_TARGET = {250: 0.020, 100_000: 1.0}
AUTO_RATIO = 3.0
NAMES = ("gain", "deadtime_s", "lag_s")


def record(n: int, seed: int = 28) -> tuple[FloatArray, FloatArray]:
    """The PV and MV of the case, ``n`` samples: (PV, MV) in engineering units."""
    rng = np.random.default_rng(seed)
    levels = rng.choice([-1.0, 1.0], size=n // HOLD + 1)
    u = np.repeat(levels, HOLD)[:n]
    u[:HOLD] = 0.0  # at rest before the first move
    y = GAIN * first_order_response(LAG_S, DEADTIME_S, TS, u) + rng.normal(0.0, NOISE, n)
    return y + 50.0, u + 40.0


def timed(n: int, model: str, repeats: int) -> tuple[float, float, FitResult]:
    """Best CPU time and median wall time of ``repeats`` fits, s, and the last fit."""
    y, u = record(n)
    cpu: list[float] = []
    wall: list[float] = []
    result: FitResult | None = None
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        result = fit(y, {"mv": u}, TS, model=model)  # type: ignore[arg-type]  # a choice here
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    assert result is not None
    return min(cpu), statistics.median(wall), result


def estimates(result: FitResult) -> dict[str, Any]:
    """The fit's structure, estimates and 95 % intervals, for ``--estimates``."""
    p = result.paths[0]
    m = p.model
    return {
        "type": m.type,
        "gain": m.gain,
        "deadtime_s": m.deadtime_s,
        "lag_s": m.lag_s,
        "lag2_s": m.lag2_s,
        "ci95": {k: list(v) for k, v in p.ci95.items()},
        "grade": p.grade,
    }


def _ms(s: float) -> str:
    return f"{1000.0 * s:.0f} ms" if s < 10.0 else f"{s:.1f} s"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sizes", default="250,10000,100000")
    ap.add_argument("--estimates", type=Path, help="write the fits' estimates to this JSON")
    ap.add_argument("--compare", type=Path, help="an --estimates file to compare with")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    print(
        f"Random ±1 steps held {HOLD} scans, K {GAIN}, θ {DEADTIME_S} s, τ {LAG_S} s, "
        f"scan {TS} s, noise {NOISE}; CPU best of {args.repeats}, wall median.\n"
    )
    print("| samples | FOPDT CPU | FOPDT wall | target | auto CPU | auto wall | auto/FOPDT |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    found: dict[str, Any] = {}
    for n in sizes:
        f_cpu, f_wall, f_res = timed(n, "fopdt", args.repeats)
        a_cpu, a_wall, a_res = timed(n, "auto", args.repeats)
        target = FOPDT_TARGET.get(n)
        print(
            f"| {n:,} | {_ms(f_cpu)} | {_ms(f_wall)} | {_ms(target) if target else '—'} | "
            f"{_ms(a_cpu)} | {_ms(a_wall)} | {a_cpu / f_cpu:.1f}× (≤ {AUTO_RATIO:g}×) |"
        )
        found[f"{n}/fopdt"] = estimates(f_res)
        found[f"{n}/auto"] = estimates(a_res)
    print()
    print("| fit | type | gain | deadtime (s) | lag (s) | grade |")
    print("| --- | --- | ---: | ---: | ---: | --- |")
    for key, e in found.items():
        print(
            f"| {key} | {e['type']} | {e['gain']:.5f} | {e['deadtime_s']:.4f} | "
            f"{e['lag_s']:.4f} | {e['grade']} |"
        )
    if args.estimates:
        args.estimates.write_text(json.dumps(found, indent=1))
    if args.compare:
        _compare(json.loads(args.compare.read_text()), found)


def _compare(old: dict[str, Any], new: dict[str, Any]) -> None:
    """Print new − old of each estimate, in units of the old 95 % half-width."""
    print("\nnew − old, in half-widths of the old 95 % interval:\n")
    print("| fit | type old → new | gain | deadtime | lag |")
    print("| --- | --- | ---: | ---: | ---: |")
    for key in new:
        if key not in old:
            continue
        a, b = old[key], new[key]
        cells = []
        for name in NAMES:
            lo, hi = a["ci95"].get(name, (float("nan"), float("nan")))
            half = (hi - lo) / 2.0
            cells.append(f"{(b[name] - a[name]) / half:+.2e}" if half > 0 else "—")
        print(f"| {key} | {a['type']} → {b['type']} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
