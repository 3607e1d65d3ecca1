"""``stepagent approve``: an operator's signed approval of a plan file, and the plan card
and prompt that ``run --approve-as`` shows too."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from agent.cli.arguments import Subcommands
from agent.settings import Settings

__all__ = ["add_parser", "command", "confirm", "sign"]


def add_parser(sub: Subcommands) -> None:
    """The ``stepagent approve`` arguments."""
    approve = sub.add_parser(
        "approve", help="sign an operator's approval of a plan file (what 'run' needs)"
    )
    approve.add_argument("plan", type=Path, help="plan file (YAML)")
    approve.add_argument(
        "--as", dest="approver", required=True, metavar="NAME", help="who approves"
    )
    approve.add_argument("--yes", action="store_true", help="without the interactive prompt")
    approve.add_argument(
        "--valid-for", type=float, default=8.0, metavar="HOURS", help="approval lifetime"
    )


def command(args: argparse.Namespace, settings: Settings) -> int:
    """Show the plan, take the approver's ``yes`` and store the signed approval."""
    _run_approve(args, settings)
    return 0


def _plan_card(plan: Any) -> str:
    """The plan as the approver reads it: its MVs and limits, CVs, duration and stop rule."""
    lines = [f"plan {plan.name!r}: {plan.description}", f"  server {plan.server.endpoint}"]
    for mv in plan.mvs:
        lines.append(
            f"  MV {mv.node} ({mv.tag} in {mv.mode}): {mv.low:g} .. {mv.high:g}, max move "
            f"{mv.max_move:g}, {mv.signal.kind} ±{mv.signal.amplitude:g}"
        )
    for cv in plan.cvs:
        soft = ""
        if cv.has_soft:
            lo = f"{cv.soft_low:g}" if cv.soft_low is not None else "-"
            hi = f"{cv.soft_high:g}" if cv.soft_high is not None else "-"
            soft = f"; moves held or reversed beyond {lo} .. {hi}"
        lines.append(f"  CV {cv.tag}: abort outside {cv.low:g} .. {cv.high:g}{soft}")
    lines.append(f"  at most {plan.max_duration_s / 3600:g} h, scan {plan.scan_s:g} s")
    stop = plan.stop_when
    if stop is not None:
        more = (
            f"; if not, on up to {stop.max_duration_s / 3600:g} h"
            if stop.max_duration_s is not None and stop.max_duration_s > plan.max_duration_s
            else ""
        )
        lines.append(
            f"  ends early once every gain is known to ±{100 * stop.gain_ci95_rel:g} % and "
            f"every response to ±{100 * stop.dynamics_ci95_rel:g} % (after at least "
            f"{stop.min_duration_s / 60:g} min){more}"
        )
    return "\n".join(lines)


def confirm(plan: Any, approver: str, yes: bool) -> None:
    """Show the plan and have the operator type ``yes`` (before any connection).

    Raises
    ------
    ApprovalError
        When anything but ``yes`` is typed (or the prompt is closed).
    """
    from agent.errors import ApprovalError

    print(_plan_card(plan))
    if yes:
        return
    try:
        answer = input(f"approve this test as {approver!r}? type yes: ")
    except (EOFError, KeyboardInterrupt):
        answer = ""
    if answer.strip().lower() != "yes":
        raise ApprovalError("not approved: nothing was written")


def sign(args: argparse.Namespace, settings: Settings, plan: Any, approver: str, now: Any) -> Any:
    """Sign and store the approval of ``args.plan`` (valid ``args.valid_for`` hours)."""
    from agent.run import ApprovalKeys, ApprovalStore, approve, file_sha256

    keys = ApprovalKeys.load_or_create(settings.data_dir / "keys")
    approval = approve(
        plan,
        approver,
        keys,
        now=now,
        valid_for_s=args.valid_for * 3600,
        plan_file_sha256=file_sha256(args.plan),
    )
    path = ApprovalStore(settings.data_dir / "approvals").save(approval)
    print(f"approved by {approval.approved_by} until {approval.expires_at.isoformat()}: {path}")
    return approval


def _run_approve(args: argparse.Namespace, settings: Settings) -> None:
    from datetime import UTC, datetime

    from agent.plan import load_plan

    plan = load_plan(args.plan)
    confirm(plan, args.approver, args.yes)
    sign(args, settings, plan, args.approver, datetime.now(UTC))
