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
    shared: list[structlog.types.Processor] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
        structlog.processors.StackInfoRenderer(),
        structlog.processors.format_exc_info,
    ]
    structlog.configure(
        processors=[*shared, renderer],
        wrapper_class=structlog.make_filtering_bound_logger(numeric),
        # Resolve sys.stderr when a logger is made, not once: tests and embedding
        # applications replace it. Not caching costs microseconds per event.
        logger_factory=_stderr_logger,
        cache_logger_on_first_use=False,
    )
    # asyncua (and uvicorn, apscheduler) log through the standard library: their lines
    # go through the same processors and renderer, so a user sees one format (and a log
    # shipper one JSON schema), with the library's logger name. Their chatter is kept at
    # warning and above.
    root = logging.getLogger()
    for handler in [h for h in root.handlers if isinstance(h, _StderrHandler)]:
        root.removeHandler(handler)
    handler = _StderrHandler()
    handler.setFormatter(
        structlog.stdlib.ProcessorFormatter(
            processors=[structlog.stdlib.ProcessorFormatter.remove_processors_meta, renderer],
            foreign_pre_chain=[*shared, _record_name],
        )
    )
    root.addHandler(handler)
    root.setLevel(max(numeric, logging.WARNING))


class _StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]  # generic in its stream
    """A handler that writes to whatever ``sys.stderr`` is when a record comes (tests and
    embedding applications replace it)."""

    @property  # always the current stderr
    def stream(self) -> object:
        return sys.stderr

    @stream.setter
    def stream(self, _value: object) -> None:
        pass  # StreamHandler.__init__ sets it; the property always answers sys.stderr


def _record_name(
    _logger: object, _method: str, event: structlog.types.EventDict
) -> structlog.types.EventDict:
    """A standard-library record's logger name, as ``logger`` (asyncua.client.client)."""
    record = event.get("_record")
    if isinstance(record, logging.LogRecord):
        event["logger"] = record.name
    return event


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
