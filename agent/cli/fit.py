"""``stepagent fit``: models from run directories, data files or the historian."""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

from agent.cli.arguments import ProgressLine, Subcommands, iso_window
from agent.dcs.connect import dcs_client
from agent.settings import Settings

__all__ = ["add_parser", "command"]


def add_parser(sub: Subcommands) -> None:
    """The ``stepagent fit`` arguments."""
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


def command(args: argparse.Namespace, settings: Settings) -> int:
    """Fit the history of ``--history``'s plan, or the run directories or data file given."""
    if args.history is not None:
        asyncio.run(_run_fit_history(args, settings))
    else:
        _run_fit(args)
    return 0


def _run_fit(args: argparse.Namespace) -> None:
    import json

    from agent.errors import DataFileError
    from agent.identify import IdentificationError
    from agent.identify.report import summary
    from agent.records import parse_slice
    from agent.records.datafile import fit_records, read_records

    if not args.data:
        raise DataFileError(
            "command line", "data", None, "give a run directory, a file or --history"
        )
    if all(d.is_dir() for d in args.data):
        from agent.run.fits.fitting import fit_run, fit_runs
        from agent.run.record.rundir import RunDir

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

    from agent.history.window import fit_history
    from agent.plan import load_plan
    from agent.records import TimeSlice, parse_slice

    windows: list[TimeSlice] = []
    if args.start is not None or args.end is not None or not args.window:
        windows.append(TimeSlice(*iso_window(args.start, args.end)))
    windows += [parse_slice(v, "--window") for v in args.window]
    excluded = [parse_slice(v) for v in args.exclude]
    plan = load_plan(args.history)
    first = windows[0].start
    out = args.out or settings.data_dir / "fits" / f"{plan.name}-{first:%Y%m%dT%H%M%SZ}"
    progress = ProgressLine("reading history")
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
    progress.close()
    if args.json:
        print(json.dumps(doc, allow_nan=False, default=float))
    else:
        print((out / "summary.txt").read_text(encoding="utf-8"), end="")
        print(f"models, step responses and report written in {out}")
