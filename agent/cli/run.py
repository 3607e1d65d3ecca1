"""``stepagent run``, ``recover`` and ``demo``: a step test through its abort path, the
return of runs that did not finish, and the whole job on the simulated heater."""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
import sys
from pathlib import Path
from typing import Any

from agent.cli.approve import confirm, sign
from agent.cli.arguments import Subcommands
from agent.dcs.connect import dcs_client, opcua_password
from agent.errors import StepAgentError
from agent.logs import configure_logging
from agent.settings import Settings

__all__ = ["add_demo", "add_recover", "add_run", "demo_command", "recover_command", "run_command"]


def add_run(sub: Subcommands) -> None:
    """The ``stepagent run`` arguments."""
    run = sub.add_parser("run", help="run a step test of an approved plan (a manual trigger)")
    run.add_argument("plan", type=Path, help="plan file (YAML)")
    run.add_argument(
        "--approve-as",
        metavar="NAME",
        help="approve it here and now (interactive), instead of 'stepagent approve' first",
    )
    run.add_argument("--yes", action="store_true", help="with --approve-as: without the prompt")
    run.add_argument(
        "--valid-for", type=float, default=8.0, metavar="HOURS", help="with --approve-as: lifetime"
    )
    run.add_argument(
        "--lockstep",
        action="store_true",
        help="drive a simulated server's clock (stepagent sim --lockstep); simulation only",
    )


def add_recover(sub: Subcommands) -> None:
    """The ``stepagent recover`` arguments."""
    recover = sub.add_parser("recover", help="return the MVs of runs that did not finish")
    recover.add_argument("runs", type=Path, nargs="*", help="run directories (default: all)")
    recover.add_argument("--lockstep", action="store_true", help="simulated server in lockstep")


def add_demo(sub: Subcommands) -> None:
    """The ``stepagent demo`` arguments."""
    demo = sub.add_parser("demo", help="the whole job on the simulated fired heater")
    demo.add_argument("--out", type=Path, help="where the run directories go")


def run_command(args: argparse.Namespace, settings: Settings) -> int:
    """Run the plan's test (approved here with ``--approve-as``); 0 done, 1 aborted, 2 failed."""
    from agent.plan import load_plan

    plan = load_plan(args.plan)
    opcua_password(plan, settings)  # a missing password is said before the approval
    if args.approve_as is not None:
        confirm(plan, args.approve_as, args.yes)
    return asyncio.run(_run_run(args, settings, plan))


def recover_command(args: argparse.Namespace, settings: Settings) -> int:
    """Return the MVs of the runs given (default: every unfinished one)."""
    return asyncio.run(_run_recover(args, settings))


def demo_command(args: argparse.Namespace, settings: Settings) -> int:
    """The demo, its story on standard output (the log quieter unless asked for)."""
    if settings.log_level == "info" and "STEPAGENT_LOG_LEVEL" not in os.environ:
        configure_logging(settings.log_format, "warning")  # the demo prints its story
    return asyncio.run(_run_demo(args, settings))


class _ProgressPrinter:
    """Progress of a running test: one updating line on a terminal, else every tenth."""

    def __init__(self) -> None:
        import time

        self._tty = sys.stdout.isatty()
        self._clock = time.monotonic
        self._last = -1.0
        self._tenth = -1

    def __call__(self, p: Any) -> None:
        total = p.elapsed_s + p.remaining_s
        if self._tty:
            if self._clock() - self._last >= 0.2 or p.remaining_s == 0:
                self._last = self._clock()
                print(f"\r{p.line()[:200]:<200}", end="", flush=True)
            return
        tenth = int(10 * p.elapsed_s / total) if total > 0 else 10
        if tenth != self._tenth:
            self._tenth = tenth
            print(f"  {p.line()}", flush=True)

    def done(self) -> None:
        if self._tty and self._last >= 0:
            print()
        self._last, self._tenth = -1.0, -1


def _outcome_lines(outcome: Any) -> str:
    """How a run ended: its state and reason, each MV's return, its directory and models."""
    lines = [f"{outcome.state}: {outcome.reason}"]
    lines += [f"  {r.node}: {r.status.value} — {r.message}" for r in outcome.returns]
    lines.append(f"  run directory: {outcome.run_dir.path}")
    if outcome.models:
        summary = outcome.run_dir.path / "summary.txt"
        lines.append(summary.read_text(encoding="utf-8").rstrip())
    return "\n".join(lines)


def _stop_on_signals(stop: asyncio.Event) -> None:
    """SIGINT and SIGTERM end the test through its abort path (not by cancelling it)."""
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)


async def _clock_for(dcs: Any, lockstep: bool) -> Any:
    from agent.run.record.clock import LockstepClock, WallClock

    if lockstep:
        from agent.dcs.simclock import simulation_advance

        sim = await simulation_advance(dcs)
        return LockstepClock(sim.start, sim.advance)
    return WallClock()


def _say_recovery(scan: Any) -> None:
    for rec in scan.recovered:
        print(f"recovered {rec.run_dir.path} (died in {rec.died_in}): {rec.state}")
        for r in rec.returns:
            print(f"  {r.node}: {r.status.value} — {r.message}")
    for rd, why in scan.set_aside:
        print(f"set aside {rd.path}: {why}")
    for rd, why in scan.skipped:
        print(f"left alone {rd.path}: {why}")


async def _run_run(args: argparse.Namespace, settings: Settings, plan: Any) -> int:
    from agent.run import ApprovalKeys, ApprovalStore, RunState, execute, recover_all

    keys = ApprovalKeys.load_or_create(settings.data_dir / "keys")
    approval = None
    if args.approve_as is None:
        approval = ApprovalStore(settings.data_dir / "approvals").find(args.plan)
        approval.check_genuine(plan, keys)  # before connecting; expiry in plant time later
    stop = asyncio.Event()
    _stop_on_signals(stop)
    runs = settings.data_dir / "runs"
    async with dcs_client(plan, settings) as dcs:
        clock = await _clock_for(dcs, args.lockstep)
        scan = await recover_all(runs, dcs, clock, keys)
        _say_recovery(scan)
        for rd in scan.mapped_otherwise:  # another unit's plan: through its own tag map
            await _recover_one(rd, settings, keys, args.lockstep)
        if approval is None:
            approval = sign(args, settings, plan, args.approve_as, clock.now())
        show = _ProgressPrinter()
        outcome = await execute(
            plan, approval, dcs, clock, runs, keys=keys, stop=stop, progress=show
        )
        show.done()
    print(_outcome_lines(outcome))
    return {RunState.DONE: 0, RunState.ABORTED: 1}.get(outcome.state, 2)


async def _run_recover(args: argparse.Namespace, settings: Settings) -> int:
    from agent.run import ApprovalKeys, RunDir, RunState

    keys = ApprovalKeys.load_or_create(settings.data_dir / "keys")
    scan = RunDir.scan(settings.data_dir / "runs")
    runs = [RunDir(p) for p in args.runs] or list(scan.unfinished)
    for rd, why in scan.unreadable if not args.runs else ():
        rd.set_aside(f"unreadable: {why}")
        print(f"set aside {rd.path}: unreadable: {why}")
    if not runs:
        print("no unfinished runs")
        return 0
    worst = 0
    for rd in runs:
        state = await _recover_one(rd, settings, keys, args.lockstep)
        worst = max(worst, 0 if state is RunState.ABORTED else 2)
    return worst


async def _recover_one(rd: Any, settings: Settings, keys: Any, lockstep: bool) -> Any:
    """Recover one run through a client of its own plan (its server, its tag map) and
    say how it ended; the state it ended in, ``None`` when it could not be recovered."""
    from agent.run import recover
    from agent.run.recovery import RecoveryScan

    try:
        plan = rd.plan()
        async with dcs_client(plan, settings) as dcs:
            rec = await recover(rd, dcs, await _clock_for(dcs, lockstep), keys)
    except StepAgentError as exc:
        # One line per run that cannot be recovered; the others are still tried.
        print(f"{rd.path}: not recovered — {exc}")
        return None
    _say_recovery(RecoveryScan((rec,)))
    return rec.state


async def _run_demo(args: argparse.Namespace, settings: Settings) -> int:
    import time

    from agent.demo import run_demo
    from agent.identify.report import format_time

    out = args.out or settings.data_dir / "demo"
    t0 = time.monotonic()
    show = _ProgressPrinter()

    def say(line: str) -> None:
        show.done()
        print(line, flush=True)

    # asyncua warns about the demo's loopback-only None endpoint; the demo says it itself.
    # Only for the demo: the level is the process's, and main() may be called in-process.
    asyncua_log = logging.getLogger("asyncua")
    level = asyncua_log.level
    asyncua_log.setLevel(logging.ERROR)
    try:
        result = await run_demo(settings.config_dir, out, say=say, progress=show)
    finally:
        asyncua_log.setLevel(level)
    show.done()
    print()
    for outcome in (result.open_loop, result.closed_loop):
        print(_outcome_lines(outcome))
        print()
    print("true models (config/plants/fired_heater.yaml):")
    for m in result.true_models:
        cond = ", ".join(f"{k} {v}" for k, v in m["conditions"].items())
        print(
            f"  {m['pv']} / {m['mv']}: gain {m['gain']:g}, deadtime "
            f"{format_time(m['deadtime_s'], 'min')}, lag {format_time(m['lag_s'], 'min')} ({cond})"
        )
    print(f"demo finished in {time.monotonic() - t0:.0f} s; run directories under {out}")
    ok = all(o.state.value == "DONE" for o in (result.open_loop, result.closed_loop))
    return 0 if ok else 1
