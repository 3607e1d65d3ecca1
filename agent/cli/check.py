"""``stepagent check``: the pre-test gate of a plan against its server."""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

from agent.cli.arguments import Subcommands
from agent.dcs.connect import dcs_client
from agent.settings import Settings

__all__ = ["add_parser", "command"]


def add_parser(sub: Subcommands) -> None:
    """The ``stepagent check`` arguments."""
    check = sub.add_parser("check", help="run the pre-test gate of a plan against its server")
    check.add_argument("plan", type=Path, help="plan file (YAML)")
    check.add_argument("--json", action="store_true", help="print one JSON object")


def command(args: argparse.Namespace, settings: Settings) -> int:
    """Run the gate; 0 on GO or WAIT (nothing failed; the skipped checks listed), 1 on NO-GO."""
    return asyncio.run(_run_check(args, settings))


async def _run_check(args: argparse.Namespace, settings: Settings) -> int:
    import json

    from agent.checks.gate import run_gate
    from agent.plan import load_plan

    plan = load_plan(args.plan)
    async with dcs_client(plan, settings) as dcs:
        report = await run_gate(plan, dcs)
    print(json.dumps(report.to_dict(), default=float) if args.json else report.table())
    return 0 if report.go else 1
