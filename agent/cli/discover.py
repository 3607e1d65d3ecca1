"""``stepagent discover``: a plan's models found in routine history (issue 28)."""

from __future__ import annotations

import argparse
import asyncio
import json
from pathlib import Path
from typing import Any

from agent.cli.arguments import ProgressLine, Subcommands, iso_window
from agent.dcs.connect import dcs_client
from agent.settings import Settings

__all__ = ["add_parser", "command", "said"]


def add_parser(sub: Subcommands) -> None:
    """The ``stepagent discover`` arguments."""
    p = sub.add_parser(
        "discover",
        help="find the episodes of routine history that identify a plan's models, and fit "
        "each pair over its own",
    )
    p.add_argument("plan", type=Path, help="the plan: its tags, loops, modes, scan and priors")
    p.add_argument("--start", required=True, help="window start, ISO 8601 (UTC without a zone)")
    p.add_argument("--end", required=True, help="window end, ISO 8601 (UTC without a zone)")
    p.add_argument("--pv", action="append", default=[], help="only this CV (repeatable)")
    p.add_argument("--mv", action="append", default=[], help="only this input (repeatable)")
    p.add_argument("--out", type=Path, help="the discovery's directory")
    p.add_argument("--json", action="store_true", help="print discover.json")


def command(args: argparse.Namespace, settings: Settings) -> int:
    """Discover the plan's models over the window; print what was found."""
    asyncio.run(_discover(args, settings))
    return 0


async def _discover(args: argparse.Namespace, settings: Settings) -> None:
    from agent.history.discover import discover
    from agent.plan import load_plan

    start, end = iso_window(args.start, args.end)
    plan = load_plan(args.plan)
    out = args.out or settings.data_dir / "discover" / f"{plan.name}-{start:%Y%m%dT%H%M%SZ}"
    progress = ProgressLine("searching history")
    async with dcs_client(plan, settings) as dcs:
        doc = await discover(
            plan,
            dcs,
            start,
            end,
            out,
            pvs=args.pv,
            mvs=args.mv,
            progress=progress,
            plan_file=str(args.plan),
        )
    progress.close()
    if args.json:
        print(json.dumps(doc, allow_nan=False, default=float))
    else:
        print(said(doc), end="")
        print(f"episodes and models written in {out}")


def said(doc: dict[str, Any]) -> str:
    """A discovery in words: per pair, its episodes kept and refused, and its model."""
    lines = []
    for p in doc["pairs"]:
        codes: dict[str, int] = {}
        for r in p["refused"]:
            codes[r["code"]] = codes.get(r["code"], 0) + 1
        refused = ", ".join(f"{n} {c}" for c, n in sorted(codes.items())) or "none"
        lines.append(
            f"{p['pv']} against {p['mv']}: {len(p['kept'])} episodes kept, refused: {refused}"
        )
        m = p.get("model")
        if m:
            lines.append(
                f"  {m['type']}: gain {m['gain']:.4g}, deadtime {m['deadtime_s']:.4g} s, "
                f"lag {m['lag_s']:.4g} s, grade {m['grade']} (fitted in {p['fit']})"
            )
            needs = (p.get("excitation") or {}).get("needs")
            if needs:
                lines.append(f"  {needs}")
        else:
            lines.append(
                f"  not identifiable from this window: {p.get('not_identifiable') or p.get('fit')}"
            )
    return "\n".join(lines) + "\n"
