"""``stepagent design``: the test signals of a plan, their predicted precision, a plot."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agent.cli.arguments import Subcommands
from agent.settings import Settings

if TYPE_CHECKING:
    from agent.signals.plan_design import MvDesign

__all__ = ["add_parser", "command"]


def add_parser(sub: Subcommands) -> None:
    """The ``stepagent design`` arguments."""
    design = sub.add_parser("design", help="design the test signals of a plan")
    design.add_argument("plan", type=Path, help="plan file (YAML)")
    design.add_argument("--json", action="store_true", help="print one JSON object")
    design.add_argument("--plot", type=Path, help="draw the schedules into this PNG")


def command(args: argparse.Namespace, settings: Settings) -> int:
    """Design and print (or ``--json``) the plan's signals; draw them with ``--plot``."""
    _run_design(args)
    return 0


def _run_design(args: argparse.Namespace) -> None:
    import json
    from dataclasses import asdict

    from agent.plan import load_plan
    from agent.signals import correlation_bound
    from agent.signals.plan_design import design_plan

    plan = load_plan(args.plan)
    designs = design_plan(plan)
    cross = (
        correlation_bound([d.schedule for d in designs], plan.scan_s, 50)
        if len(designs) > 1
        else None
    )
    cv_limits = {cv.tag: (cv.low, cv.high) for cv in plan.cvs}
    if args.json:
        out = {
            "plan": plan.name,
            "cross_correlation": cross,
            "mvs": [
                {
                    "mv": d.mv,
                    "schedule": asdict(d.schedule),
                    "report": asdict(d.report),
                    "alternatives": {
                        k: (asdict(v) if not isinstance(v, str) else {"refused": v})
                        for k, v in d.alternatives.items()
                    },
                    "recommended": d.recommended,
                    "recommendation": d.recommendation,
                    "early_end": d.early_end,
                }
                for d in designs
            ],
        }
        print(json.dumps(out))
    else:
        for d in designs:
            print(f"{d.mv}: {d.schedule.kind}, {d.schedule.rule}")
            pv = d.mv.rsplit(".", 1)[0] + ".PV"
            if pv in cv_limits:
                lo, hi = cv_limits[pv]
                print(f"  {pv} limits {lo:g} .. {hi:g}: room for ±{(hi - lo) / 2:g} at most")
            print(
                f"  {'kind':<10}{'duration':>10}{'moves':>7}{'largest':>9}"
                f"{'PV excursion':>14}{'gain ±95% (CRB)':>17}"
            )
            rows = {d.schedule.kind: d.report, **d.alternatives}
            for kind, rep in rows.items():
                mark = "*" if kind == d.schedule.kind else " "
                if isinstance(rep, str):
                    print(f"  {kind:<8}{mark} refused: {rep}")
                    continue
                exc = f"{rep.pv_excursion:.3g}" if rep.pv_excursion is not None else "-"
                ci = (
                    f"{rep.gain_ci95_halfwidth:.3g}" if rep.gain_ci95_halfwidth is not None else "-"
                )
                print(
                    f"  {kind:<8}{mark} {rep.duration_s / 3600:>8.2f} h{rep.moves:>7}"
                    f"{rep.largest_move:>9.3g}{exc:>14}{ci:>17}"
                )
            _print_precision(d, "stop_when" if plan.stop_when else "default")
        if cross is not None:
            print(f"largest cross-correlation between MVs: {cross:.3f}")
    if args.plot:
        _plot_designs(designs, plan.scan_s, args.plot)
        print(f"schedules drawn in {args.plot}")


def _print_precision(design: MvDesign, source: str) -> None:
    """The predicted intervals of each kind against the target, and the kind recommended."""
    rows = {design.schedule.kind: design.report, **design.alternatives}
    judged = {
        k: r.precision
        for k, r in rows.items()
        if not isinstance(r, str) and r.precision is not None
    }
    if not judged:
        print(f"  {design.recommendation}")
        return

    def pct(fraction: float | None) -> str:
        if fraction is None:
            return "-"
        v = 100.0 * fraction
        return f"{v:.0f}" if v >= 10.0 or not math.isfinite(v) else f"{v:.2g}"

    first = next(iter(judged.values()))
    print(
        f"  predicted 95 % half-widths (CRB) against the target ({source}): gain "
        f"±{100 * first.gain_target:g} %, response ±{100 * first.dynamics_target:g} %"
    )
    print(
        f"  {'kind':<10}{'gain ±% end':>12}{'after 1 h':>11}{'response ±%':>13}"
        f"{'to target':>11}{'moves':>7}{'amplitude for target':>22}"
    )
    for kind, p in judged.items():
        mark = "*" if kind == design.schedule.kind else " "
        when = "-" if p.time_to_target_s is None else f"{p.time_to_target_s / 60:.1f} min"
        moves = "-" if p.moves_to_target is None else str(p.moves_to_target)
        amp = f"±{p.amplitude_for_target:.3g}"
        print(
            f"  {kind:<8}{mark} {pct(p.gain_ci95_rel):>12}{pct(p.gain_ci95_rel_1h):>11}"
            f"{pct(p.dynamics_ci95_rel):>13}{when:>11}{moves:>7}{amp:>22}"
        )
    print(f"  recommended {design.recommendation}")
    if design.early_end:
        print(f"  {design.early_end}")


def _plot_designs(designs: list[Any], scan_s: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(len(designs), 1, figsize=(10, 2.6 * len(designs)), squeeze=False)
    for ax, d in zip(axes[:, 0], designs, strict=True):
        u = d.schedule.sample(scan_s)
        t = np.arange(len(u)) * scan_s / 60.0
        ax.step(t, u, where="post")
        ax.set_title(f"{d.mv}: {d.schedule.kind}")
        ax.set_xlabel("time (min)")
        ax.set_ylabel(d.mv)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
