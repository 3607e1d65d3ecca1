"""structlog set up once per process: JSON lines for machines, console for people.

Context that belongs to a whole run or tag (``run_id``, ``tag``) is bound with
:func:`structlog.contextvars.bind_contextvars` and appears on every event logged
inside it, in every task of the run.
"""

from __future__ import annotations

import logging
import sys
from typing import Literal

import structlog

__all__ = ["configure_logging", "get_logger"]


def configure_logging(
    fmt: Literal["console", "json"] = "console",
    level: Literal["debug", "info", "warning", "error"] = "info",
) -> None:
    """Configure structlog (and the standard library's root logger) once.

    Parameters
    ----------
    fmt
        ``"json"`` for one JSON object per line, ``"console"`` for aligned text.
    level
        Lowest level logged.
    """
    numeric = getattr(logging, level.upper())
    renderer: structlog.types.Processor = (
        structlog.processors.JSONRenderer()
        if fmt == "json"
        else structlog.dev.ConsoleRenderer(colors=sys.stderr.isatty())
    )
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.StackInfoRenderer(),
            structlog.processors.format_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(numeric),
        # Resolve sys.stderr when a logger is made, not once: tests and embedding
        # applications replace it. Not caching costs microseconds per event.
        logger_factory=_stderr_logger,
        cache_logger_on_first_use=False,
    )
    # asyncua logs through the standard library; keep its chatter at warning and above.
    logging.basicConfig(level=max(numeric, logging.WARNING), stream=sys.stderr)


def _stderr_logger(*_args: object) -> structlog.PrintLogger:
    return structlog.PrintLogger(sys.stderr)


def get_logger(name: str) -> structlog.stdlib.BoundLogger:
    """Return a structlog logger named after the module that asks.

    Parameters
    ----------
    name
        Usually ``__name__``.
    """
    logger: structlog.stdlib.BoundLogger = structlog.get_logger(name)
    return logger
