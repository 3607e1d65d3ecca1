"""The ``stepagent`` command: one module per subcommand (``run``, ``recover`` and ``demo``
together), each adding its own arguments and doing its own job.

Every sub-command turns a :class:`agent.errors.StepAgentError` into one line on
standard error and exit status 2; nothing else is caught here, so a real bug still
shows its traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence

# One BLAS thread, set before NumPy loads (a value set outside wins): the agent's fits run
# in worker threads beside the event loop, and OpenBLAS's own threads contend with them —
# a 4-MV, 20,000-sample fit took 1.21 s with one and 1.48 s with two on a quiet 2-core
# machine, 1.4 s against 4-7 s with the other core busy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from agent.cli import approve, check, design, discover, export, fit, run, serve, sim, users
from agent.cli.arguments import Subcommands, check_options
from agent.errors import StepAgentError
from agent.logs import configure_logging
from agent.settings import Settings, load_settings

__all__ = ["main"]

#: Each subcommand, in the order ``--help`` lists them: how it adds its arguments, and
#: what it does (returning the exit status).
_COMMANDS: dict[
    str,
    tuple[Callable[[Subcommands], None], Callable[[argparse.Namespace, Settings], int]],
] = {
    "sim": (sim.add_parser, sim.command),
    "fit": (fit.add_parser, fit.command),
    "discover": (discover.add_parser, discover.command),
    "export": (export.add_parser, export.command),
    "check": (check.add_parser, check.command),
    "design": (design.add_parser, design.command),
    "approve": (approve.add_parser, approve.command),
    "run": (run.add_run, run.run_command),
    "recover": (run.add_recover, run.recover_command),
    "serve": (serve.add_parser, serve.command),
    "users": (users.add_parser, users.command),
    "demo": (run.add_demo, run.demo_command),
}


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="stepagent", description="Automated step tests for process plants over OPC UA."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for add, _ in _COMMANDS.values():
        add(sub)
    return parser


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
        check_options(args)
        settings = load_settings()
        configure_logging(settings.log_format, settings.log_level)
        _, command = _COMMANDS[args.command]
        return command(args, settings)
    except StepAgentError as exc:
        print(f"stepagent: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"stepagent: {exc.strerror or exc}", file=sys.stderr)
        return 2
