"""Predicted gain interval against test length for PRBS, GBN and steps on TIC-101.

Run: ``python -m bench.design_bench`` (prints a Markdown table, a few seconds).

The prior is the fired heater's TIC-101 (K = 2 °C/%, θ = 267 s, τ = 186 s), the expected
PV noise 0.25 °C, amplitude ±4 % of OP, max move 10 %, minimum hold 60 s, scan 6 s.
The figure is the Cramér-Rao 95 % half-interval of the gain for an output-error fit of
the planned test, as a percentage of the gain.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent.errors import SignalDesignError
from agent.identify import ProcessModel
from agent.signals import MvEnvelope, gbn, prbs, report, steps

PRIOR = ProcessModel("fopdt", 2.0, 267.0, 186.0)


def main() -> None:
    print("| test length | PRBS ±95 % of K | GBN ±95 % of K | steps ±95 % of K |")
    print("| ---: | ---: | ---: | ---: |")
    for hours in (1, 2, 3, 4, 6, 8):
        env = MvEnvelope(40.0, 60.0, 10.0, 60.0, hours * 3600.0, 6.0)
        cells = []
        for kind in ("prbs", "gbn", "steps"):
            try:
                if kind == "prbs":
                    s = prbs("TIC-101.OP", 50.0, 4.0, env, 267.0, 186.0)
                elif kind == "gbn":
                    s = gbn("TIC-101.OP", 50.0, 4.0, env, 267.0, 186.0, hours * 3600.0, seed=1)
                else:
                    s = steps("TIC-101.OP", 50.0, 4.0, env, 267.0, 186.0, hours * 3600.0, seed=1)
                r = report("TIC-101.OP", s, 6.0, PRIOR, 0.25)
                assert r.gain_ci95_halfwidth is not None
                cells.append(
                    f"{100 * r.gain_ci95_halfwidth / PRIOR.gain:.2f} % "
                    f"({s.duration_s / 3600:.1f} h)"
                )
            except SignalDesignError as exc:
                cells.append("refused: " + str(exc).split(": ", 1)[1][:40])
        print(f"| {hours} h | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
