"""``stepagent export``: one model matrix (CVs × MVs, then DVs) from run directories,
``models.json`` files or the model catalog (``--catalog --instance U``: each pair's model
approved for use), as a DMCplus-style model file, CSV, MATLAB or python-control."""

from __future__ import annotations

import argparse
from pathlib import Path

from agent.cli.arguments import Subcommands
from agent.errors import ConfigError
from agent.export.control import write_control
from agent.export.dmc import write_dmc
from agent.export.mat import write_mat
from agent.export.matrix import Source, build_matrix, load_source
from agent.export.matrix_csv import write_matrix_csv
from agent.service.catalog_source import catalog_sources
from agent.service.db import Database, default_url
from agent.settings import Settings

__all__ = ["FORMATS", "add_parser", "command"]

FORMATS = ("dmc", "csv", "mat", "control")


def _pair(text: str) -> tuple[str, str]:
    cv, sep, ind = text.partition("/")
    if not sep or not cv or not ind:
        raise argparse.ArgumentTypeError(f"{text!r}: want CV/INDEPENDENT, e.g. TIC-101.PV/FUEL")
    return cv, ind


def add_parser(sub: Subcommands) -> None:
    """The ``stepagent export`` arguments."""
    p = sub.add_parser(
        "export", help="write the model matrix of runs for an MPC package (dmc, csv, mat, control)"
    )
    p.add_argument(
        "sources",
        nargs="*",
        type=Path,
        metavar="SOURCE",
        help="run directory or models.json (per pair the newest run's model)",
    )
    p.add_argument(
        "--catalog",
        action="store_true",
        help="the source is the service's model catalog (its database URL setting)",
    )
    p.add_argument(
        "--instance", metavar="U", help="with --catalog: the instance whose models (required)"
    )
    p.add_argument(
        "--approved",
        default="current",
        metavar="current|newest",
        help="with --catalog: each pair's current approved model (default) or its newest approved",
    )
    p.add_argument(
        "--condition",
        action="append",
        default=[],
        metavar="LOOP=MODE",
        help="with --catalog: only models fitted with the loop in this mode (repeatable)",
    )
    # Not `choices=`: an unknown format gets the one-line message of every bad input.
    p.add_argument("--format", required=True, metavar="|".join(FORMATS), help="file format")
    p.add_argument("--out", required=True, type=Path, metavar="PATH", help="file to write")
    p.add_argument(
        "--interval",
        type=float,
        metavar="S",
        help="controller interval, s (default: the sources' scan)",
    )
    p.add_argument(
        "--coefficients",
        type=int,
        metavar="N",
        help="coefficients per curve (default: the slowest curve's settling)",
    )
    p.add_argument(
        "--cascade-sp",
        action="store_true",
        help="a cascade primary's curves per unit of its secondary's SP",
    )
    p.add_argument(
        "--exclude",
        action="append",
        type=_pair,
        default=[],
        metavar="CV/IND",
        help="zero this curve (repeatable)",
    )
    p.add_argument(
        "--pade", type=int, metavar="N", help="control format: also a Padé approximation of order N"
    )


def _from_catalog(args: argparse.Namespace, settings: Settings) -> list[Source]:
    """The catalog's approved models of ``--instance``, each pair's as ``--approved``
    says; what was chosen and what was left out printed."""
    if args.sources:
        raise ConfigError("command line", "SOURCE", str(args.sources[0]), "not with --catalog")
    if not args.instance:
        raise ConfigError("command line", "--instance", "", "--catalog needs the instance")
    if args.approved not in ("current", "newest"):
        raise ConfigError("command line", "--approved", args.approved, "not current or newest")
    held: dict[str, str] = {}
    for text in args.condition:
        loop, sep, mode = str(text).partition("=")
        if not sep or not loop.strip() or not mode.strip():
            raise ConfigError("command line", "--condition", text, "not LOOP=MODE")
        held[loop.strip()] = mode.strip()
    url = settings.database_url.get_secret_value() if settings.database_url else None
    db = Database(url or default_url(settings.data_dir))
    try:
        db.migrate()
        with db.session() as session:
            got = catalog_sources(session, args.instance, args.approved, held)
    finally:
        db.close()
    for line in got.chosen:
        print(f"used {line}")
    for line in got.left_out:
        print(f"left out {line}")
    if not got.sources:
        raise ConfigError(
            "catalog", "--instance", args.instance, "no approved model of this instance"
        )
    return list(got.sources)


def command(args: argparse.Namespace, settings: Settings) -> int:
    """Build the matrix from the sources and write it in the format asked."""
    if args.format not in FORMATS:
        raise ConfigError("command line", "--format", args.format, f"not one of {FORMATS}")
    if args.interval is not None and not args.interval > 0:
        raise ConfigError("command line", "--interval", args.interval, "must be > 0 s")
    if args.pade is not None and args.format != "control":
        raise ConfigError("command line", "--pade", args.pade, "only with --format control")
    if args.pade is not None and not args.pade >= 1:
        raise ConfigError("command line", "--pade", args.pade, "must be ≥ 1")
    if not args.out.parent.is_dir():
        raise ConfigError("command line", "--out", str(args.out), "its directory does not exist")
    if args.catalog:
        sources = _from_catalog(args, settings)
    elif not args.sources:
        raise ConfigError("command line", "SOURCE", "", "give run directories or --catalog")
    else:
        sources = [load_source(p) for p in args.sources]
    matrix = build_matrix(
        sources,
        args.interval,
        args.coefficients,
        cascade_sp=args.cascade_sp,
        exclude=args.exclude,
    )
    if args.format == "dmc":
        write_dmc(args.out, matrix, [s.name for s in sources])
    elif args.format == "csv":
        write_matrix_csv(args.out, matrix)
    elif args.format == "mat":
        write_mat(args.out, matrix)
    else:
        write_control(args.out, matrix, args.pade)
    zeroed = len(matrix.zeroed())
    print(
        f"{args.out}: {len(matrix.cvs)} CVs × {len(matrix.independents)} independents, "
        f"{matrix.n_coefficients} coefficients at {matrix.interval_s:g} s, {zeroed} zeroed"
    )
    return 0
