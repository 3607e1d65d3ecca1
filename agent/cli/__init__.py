"""The ``stepagent`` command.

Every sub-command turns a :class:`agent.errors.StepAgentError` into one line on
standard error and exit status 2; nothing else is caught here, so a real bug still
shows its traceback.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

# One BLAS thread, set before NumPy loads (a value set outside wins): the agent's fits run
# in worker threads beside the event loop, and OpenBLAS's own threads contend with them —
# a 4-MV, 20,000-sample fit took 1.21 s with one and 1.48 s with two on a quiet 2-core
# machine, 1.4 s against 4-7 s with the other core busy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from agent.dcs.connect import dcs_client, opcua_password
from agent.errors import ConfigError, StepAgentError
from agent.logs import configure_logging
from agent.settings import Settings, load_settings

if TYPE_CHECKING:
    from agent.signals.plan_design import MvDesign

__all__ = ["main"]


def _default_plant(settings: Settings) -> Path:
    return settings.config_dir / "plants" / "fired_heater.yaml"


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="stepagent", description="Automated step tests for process plants over OPC UA."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("sim", help="serve a simulated plant over OPC UA")
    sim.add_argument("--plant", type=Path, help="plant file (default: the fired heater)")
    sim.add_argument("--host", default="127.0.0.1", help="address to listen on")
    sim.add_argument("--port", type=int, default=4840, help="TCP port")
    clock = sim.add_mutually_exclusive_group()
    clock.add_argument(
        "--speed", type=float, default=1.0, help="plant seconds per wall second (free-running)"
    )
    clock.add_argument(
        "--lockstep", action="store_true", help="advance only through Simulation.Advance"
    )
    sim.add_argument(
        "--allow-insecure",
        action="store_true",
        help="also serve the None policy with anonymous access (loopback development only)",
    )
    sim.add_argument(
        "--float32",
        action="append",
        default=[],
        metavar="TAG.PARAM",
        help="serve this analog tag as Float, as many DCSs do (repeat for several)",
    )
    sim.add_argument(
        "--layout",
        choices=["isa", "fieldbus"],
        default="isa",
        help="node names and modes: TAG.PV and mode numbers (isa), or TAG/PV.CV with "
        "Fieldbus target/actual mode bits, DeltaV style (fieldbus)",
    )
    sim.add_argument(
        "--once", action="store_true", help="start, print the endpoint and tags, and stop"
    )
    fit = sub.add_parser(
        "fit",
        help="fit models to run directories, to recorded data (CSV or parquet), or to the "
        "historian (--history PLAN --start --end)",
    )
    fit.add_argument(
        "data",
        type=Path,
        nargs="*",
        help="run directory (several: fitted as one, into --out), or CSV or parquet file",
    )
    fit.add_argument("--history", type=Path, metavar="PLAN", help="fit the plan's tags' history")
    fit.add_argument("--start", help="history window start, ISO 8601 (UTC without a zone)")
    fit.add_argument("--end", help="history window end, ISO 8601 (UTC without a zone)")
    fit.add_argument(
        "--window",
        action="append",
        default=[],
        metavar="START/END",
        help="a history window (repeatable; several are fitted as one, with --start/--end)",
    )
    fit.add_argument(
        "--exclude",
        action="append",
        default=[],
        metavar="START/END",
        help="a time slice not to fit (repeatable); history and run directories",
    )
    fit.add_argument("--out", type=Path, help="where a history or merged fit writes its files")
    fit.add_argument(
        "--allow-compressed",
        action="store_true",
        help="fit compressed history anyway (every model then warns of it)",
    )
    fit.add_argument(
        "--max-hold-s",
        type=float,
        help="longest a stored history value holds without a newer one (default 3 scans)",
    )
    fit.add_argument(
        "--mv", action="append", help="MV column (repeat for MISO); for a plan: only these inputs"
    )
    fit.add_argument("--pv", help="PV column; for a plan: only this CV")
    fit.add_argument("--time-col", help="column of timestamps or seconds")
    fit.add_argument("--ts", type=float, help="sample interval in s, without a time column")
    fit.add_argument("--model", choices=["auto", "fopdt", "integrating", "sopdt"], default="auto")
    fit.add_argument("--json", action="store_true", help="print one JSON object")
    fit.add_argument("--time-unit", choices=["min", "s"], default="min", help="for the summary")
    check = sub.add_parser("check", help="run the pre-test gate of a plan against its server")
    check.add_argument("plan", type=Path, help="plan file (YAML)")
    check.add_argument("--json", action="store_true", help="print one JSON object")
    design = sub.add_parser("design", help="design the test signals of a plan")
    design.add_argument("plan", type=Path, help="plan file (YAML)")
    design.add_argument("--json", action="store_true", help="print one JSON object")
    design.add_argument("--plot", type=Path, help="draw the schedules into this PNG")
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
    recover = sub.add_parser("recover", help="return the MVs of runs that did not finish")
    recover.add_argument("runs", type=Path, nargs="*", help="run directories (default: all)")
    recover.add_argument("--lockstep", action="store_true", help="simulated server in lockstep")
    serve = sub.add_parser(
        "serve", help="the service: scheduled and approved tests over an HTTP API, a model catalog"
    )
    serve.add_argument("--host", help="address to listen on (default STEPAGENT_SERVICE_HOST)")
    serve.add_argument("--port", type=int, help="TCP port (default STEPAGENT_SERVICE_PORT)")
    serve.add_argument(
        "--lockstep",
        action="store_true",
        help="simulation only: plant time moves only while tests wait on it (the embedded "
        "one, or a `stepagent sim --lockstep` at STEPAGENT_DCS_ENDPOINT)",
    )
    serve.add_argument(
        "--insecure-http",
        action="store_true",
        help="serve plain HTTP on a host beyond loopback (without it: TLS only there, "
        "STEPAGENT_TLS_CERT and STEPAGENT_TLS_KEY)",
    )
    users = sub.add_parser("users", help="the service's users")
    users_sub = users.add_subparsers(dest="users_command", required=True)
    roles = ["viewer", "operator", "engineer", "admin"]
    add = users_sub.add_parser("add", help="add a user (password from a prompt, or stdin)")
    add.add_argument("name", help="the user's name")
    add.add_argument("--role", required=True, choices=roles)
    users_sub.add_parser("list", help="every user, their role and tokens")
    remove = users_sub.add_parser("remove", help="remove a user (their tokens refused at once)")
    remove.add_argument("name", help="the user's name")
    set_role = users_sub.add_parser("set-role", help="give a user another role")
    set_role.add_argument("name", help="the user's name")
    set_role.add_argument("role", choices=roles)
    set_password = users_sub.add_parser(
        "set-password", help="a new password (from a prompt, or stdin); signs the user out"
    )
    set_password.add_argument("name", help="the user's name")
    demo = sub.add_parser("demo", help="the whole job on the simulated fired heater")
    demo.add_argument("--out", type=Path, help="where the run directories go")
    return parser


# Numeric options that must be finite and > 0: (attribute, flag, unit).
_POSITIVE_OPTIONS = (
    ("valid_for", "--valid-for", "hours"),
    ("ts", "--ts", "seconds"),
    ("speed", "--speed", "plant seconds per wall second"),
    ("max_hold_s", "--max-hold-s", "seconds"),
)


def _check_options(args: argparse.Namespace) -> None:
    """Refuse a NaN, infinite, zero or negative number option before anything starts.

    Raises
    ------
    ConfigError
        Naming the option, its value and why.
    """
    for attr, flag, unit in _POSITIVE_OPTIONS:
        value = getattr(args, attr, None)
        if value is not None and not (math.isfinite(value) and value > 0.0):
            raise ConfigError("command line", flag, value, f"must be a positive number of {unit}")


async def _run_check(args: argparse.Namespace, settings: Settings) -> int:
    import json

    from agent.checks.gate import run_gate
    from agent.plan import load_plan

    plan = load_plan(args.plan)
    async with dcs_client(plan, settings) as dcs:
        report = await run_gate(plan, dcs)
    print(json.dumps(report.to_dict(), default=float) if args.json else report.table())
    return 0 if report.go else 1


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


def _run_fit(args: argparse.Namespace) -> None:
    import json

    from agent.datafile import fit_records, read_records
    from agent.errors import DataFileError
    from agent.identify import IdentificationError
    from agent.identify.report import summary
    from agent.records import parse_slice

    if not args.data:
        raise DataFileError(
            "command line", "data", None, "give a run directory, a file or --history"
        )
    if all(d.is_dir() for d in args.data):
        from agent.run.fitting import fit_run, fit_runs
        from agent.run.rundir import RunDir

        rds = [RunDir(d) for d in args.data]
        excluded = [parse_slice(v) for v in args.exclude]
        if len(rds) > 1 and args.out is None:
            raise DataFileError("command line", "--out", None, "several run directories need --out")
        pvs, mvs = ([args.pv] if args.pv else []), (args.mv or [])
        if len(rds) > 1:
            doc, where = fit_runs(rds, args.out, args.model, excluded, pvs, mvs), args.out
        else:
            doc, where = fit_run(rds[0], args.model, excluded, pvs, mvs), rds[0].path
        if args.json:
            print(json.dumps(doc, allow_nan=False, default=float))
        else:
            print((where / "summary.txt").read_text(encoding="utf-8"), end="")
            print(f"models, step responses and report written in {where}")
        return
    if len(args.data) > 1:
        raise DataFileError(
            "command line",
            "data",
            str(args.data[1]),
            "one data file at a time (or run directories)",
        )
    data = args.data[0]
    if not args.pv or not args.mv:
        raise DataFileError(str(data), "--pv/--mv", None, "a data file needs --pv and --mv")
    records = read_records(data, args.pv, args.mv, args.time_col, args.ts)
    try:
        result = fit_records(records, args.model, args.pv)
    except IdentificationError as exc:
        raise DataFileError(str(data), "", args.pv, str(exc)) from None
    if args.json:
        print(json.dumps(result.to_dict(), allow_nan=False, default=float))
    else:
        print(summary(result, args.time_unit))


async def _run_fit_history(args: argparse.Namespace, settings: Settings) -> None:
    import json
    from datetime import UTC, datetime

    from agent.errors import DataFileError
    from agent.plan import load_plan
    from agent.records import TimeSlice, parse_slice
    from agent.run.history import fit_history

    def when(flag: str, value: str | None) -> datetime:
        try:
            t = datetime.fromisoformat(value or "")
        except ValueError:
            raise DataFileError("command line", flag, value, "give an ISO 8601 time") from None
        return t if t.tzinfo is not None else t.replace(tzinfo=UTC)

    windows: list[TimeSlice] = []
    if args.start is not None or args.end is not None or not args.window:
        start, end = when("--start", args.start), when("--end", args.end)
        if end <= start:
            raise DataFileError("command line", "--end", args.end, "must be after --start")
        windows.append(TimeSlice(start, end))
    windows += [parse_slice(v, "--window") for v in args.window]
    excluded = [parse_slice(v) for v in args.exclude]
    plan = load_plan(args.history)
    first = windows[0].start
    out = args.out or settings.data_dir / "fits" / f"{plan.name}-{first:%Y%m%dT%H%M%SZ}"
    tty = sys.stderr.isatty()
    shown = [-1]

    def progress(fraction: float, tag: str) -> None:
        pct = int(100 * fraction)
        if pct // (1 if tty else 10) != shown[0]:
            shown[0] = pct // (1 if tty else 10)
            line = f"reading history: {pct:3d} % ({tag})"
            print(f"\r{line:<60}" if tty else line, end="" if tty else "\n", file=sys.stderr)

    async with dcs_client(plan, settings) as dcs:
        doc = await fit_history(
            plan,
            dcs,
            windows,
            out,
            model=args.model,
            excluded=excluded,
            allow_compressed=args.allow_compressed,
            max_hold_s=args.max_hold_s,
            progress=progress,
            pvs=[args.pv] if args.pv else [],
            mvs=args.mv or [],
        )
    if tty:
        print(file=sys.stderr)
    if args.json:
        print(json.dumps(doc, allow_nan=False, default=float))
    else:
        print((out / "summary.txt").read_text(encoding="utf-8"), end="")
        print(f"models, step responses and report written in {out}")


async def _run_sim(args: argparse.Namespace, settings: Settings) -> None:
    from agent.sim import NAMESPACE_URI, Plant, SimServer, load_plant_file
    from agent.sim.security import check_insecure_host, ensure_users

    if args.allow_insecure:
        check_insecure_host(args.host)  # before the credentials file is written
    plant = Plant(load_plant_file(args.plant or _default_plant(settings)))
    users, cred_file = ensure_users(settings.sim_users, settings.data_dir)
    server = SimServer(
        plant,
        host=args.host,
        port=args.port,
        lockstep=args.lockstep,
        speed=args.speed,
        allow_insecure=args.allow_insecure,
        users=users,
        pki_dir=settings.data_dir / "sim" / "pki",
        float32=set(args.float32),
        layout=args.layout,
    )
    async with server:
        print(f"stepagent simulated plant '{plant.spec.name}'")
        print(f"  endpoint : {server.endpoint}")
        print(f"  namespace: {NAMESPACE_URI}")
        print(f"  security : {', '.join(server.policies)}")
        print(f"  users    : {', '.join(sorted(users))}", end="")
        print(f" (password in {cred_file})" if cred_file else " (from STEPAGENT_SIM_USERS)")
        clock = "lockstep (call Simulation.Advance)" if args.lockstep else f"x{args.speed:g}"
        print(f"  clock    : {clock}, plant time {plant.now.isoformat()}")
        print(f"  {'tag':<16}{'units':>6}  {'range':<16}{'access':<7}description")
        for name, info in plant.tags.items():
            rng = f"{info.eu_range[0]:g} .. {info.eu_range[1]:g}" if info.eu_range else ""
            access = ("rw" if info.writable else "r") + (" F" if name in args.float32 else "")
            shown = server.served_name(name)  # the NodeId string (the layout's)
            print(f"  {shown:<16}{info.units:>6}  {rng:<16}{access:<7}{info.description}")
        sys.stdout.flush()
        if args.once:
            return
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        async with asyncio.TaskGroup() as tg:
            if not args.lockstep:
                runner = tg.create_task(server.run_free())
            await stop.wait()
            if not args.lockstep:
                runner.cancel()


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


def _plan_card(plan: Any) -> str:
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


def _outcome_lines(outcome: Any) -> str:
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
    from agent.run.clock import LockstepClock, WallClock

    if lockstep:
        from agent.dcs.simclock import simulation_advance

        sim = await simulation_advance(dcs)
        return LockstepClock(sim.start, sim.advance)
    return WallClock()


def _confirm(plan: Any, approver: str, yes: bool) -> None:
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


def _sign(args: argparse.Namespace, settings: Settings, plan: Any, approver: str, now: Any) -> Any:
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
    _confirm(plan, args.approver, args.yes)
    _sign(args, settings, plan, args.approver, datetime.now(UTC))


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
            approval = _sign(args, settings, plan, args.approve_as, clock.now())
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


def _users(args: argparse.Namespace, settings: Settings) -> None:
    """``stepagent users add|list|remove|set-role|set-password``: on the service's
    database, each change audited as done from the command line."""
    import getpass
    from datetime import UTC, datetime

    from sqlalchemy.orm import Session

    from agent.service.db import Database, default_url
    from agent.service.schema import AuditRow
    from agent.service.users import Role, add_user, list_users, remove_user, set_password, set_role

    def password() -> str:
        if sys.stdin.isatty():
            return getpass.getpass(f"password for {args.name}: ")
        return sys.stdin.readline().rstrip("\n")

    def audited(session: Session, said: str) -> None:
        session.add(
            AuditRow(
                at=datetime.now(UTC),
                instance=settings.instance[:80],
                user=f"cli ({getpass.getuser()})"[:80],
                action=f"users {args.users_command}",
                status=0,
                detail=said,
            )
        )
        print(said)

    url = settings.database_url.get_secret_value() if settings.database_url else None
    db = Database(url or default_url(settings.data_dir))
    try:
        db.migrate()
        with db.session() as session:
            if args.users_command == "list":
                for e in list_users(session):
                    print(f"{e.name:<24} {e.role.value:<9} signed in {e.tokens}")
            elif args.users_command == "add":
                user = add_user(session, args.name, Role(args.role), password())
                audited(session, f"user {user.name!r} added as {user.role.value}")
            elif args.users_command == "remove":
                remove_user(session, args.name)
                audited(session, f"user {args.name!r} removed, signed out everywhere")
            elif args.users_command == "set-role":
                user = set_role(session, args.name, Role(args.role))
                audited(session, f"user {user.name!r} is now {user.role.value}")
            elif args.users_command == "set-password":
                user = set_password(session, args.name, password())
                audited(session, f"user {user.name!r} has a new password, signed out everywhere")
    finally:
        db.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``stepagent`` console script.

    Parameters
    ----------
    argv
        Arguments without the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 on success; 1 when the pre-test gate says NO-GO or a test was
        aborted (the MVs returned or left to the operator); 2 on a reported error or a
        failed run.
    """
    args = _build_parser().parse_args(argv)
    try:
        _check_options(args)
        settings = load_settings()
        configure_logging(settings.log_format, settings.log_level)
        if args.command == "sim":
            with contextlib.suppress(KeyboardInterrupt):
                asyncio.run(_run_sim(args, settings))
        elif args.command == "fit" and args.history is not None:
            asyncio.run(_run_fit_history(args, settings))
        elif args.command == "fit":
            _run_fit(args)
        elif args.command == "design":
            _run_design(args)
        elif args.command == "check":
            return asyncio.run(_run_check(args, settings))
        elif args.command == "approve":
            _run_approve(args, settings)
        elif args.command == "run":
            from agent.plan import load_plan

            plan = load_plan(args.plan)
            opcua_password(plan, settings)  # a missing password is said before the approval
            if args.approve_as is not None:
                _confirm(plan, args.approve_as, args.yes)
            return asyncio.run(_run_run(args, settings, plan))
        elif args.command == "recover":
            return asyncio.run(_run_recover(args, settings))
        elif args.command == "serve":
            from agent.service.server import serve

            asyncio.run(
                serve(
                    settings,
                    host=args.host or settings.service_host,
                    port=settings.service_port if args.port is None else args.port,
                    lockstep=args.lockstep,
                    insecure_http=args.insecure_http,
                )
            )
        elif args.command == "users":
            _users(args, settings)
        elif args.command == "demo":
            if settings.log_level == "info" and "STEPAGENT_LOG_LEVEL" not in os.environ:
                configure_logging(settings.log_format, "warning")  # the demo prints its story
            return asyncio.run(_run_demo(args, settings))
    except StepAgentError as exc:
        print(f"stepagent: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"stepagent: {exc.strerror or exc}", file=sys.stderr)
        return 2
    return 0
