"""What the subcommands share: their parsers' type, the checks of numeric options, ISO
times, the default plant."""

from __future__ import annotations

import argparse
import math
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import TypeAlias

from agent.errors import ConfigError, DataFileError
from agent.settings import Settings

__all__ = [
    "ProgressLine",
    "Subcommands",
    "check_options",
    "default_plant",
    "iso_time",
    "iso_window",
]

#: The ``stepagent`` parser's subcommands, which each module adds its own to (a string:
#: argparse's class is generic to type checkers only).
Subcommands: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"


def default_plant(settings: Settings) -> Path:
    """The plant ``stepagent sim`` serves without ``--plant``: the fired heater."""
    return settings.config_dir / "plants" / "fired_heater.yaml"


# Numeric options that must be finite and > 0: (attribute, flag, unit).
_POSITIVE_OPTIONS = (
    ("valid_for", "--valid-for", "hours"),
    ("ts", "--ts", "seconds"),
    ("speed", "--speed", "plant seconds per wall second"),
    ("max_hold_s", "--max-hold-s", "seconds"),
)


def iso_time(flag: str, value: str | None) -> datetime:
    """A command line's ISO 8601 time (UTC when it gives no zone).

    Raises
    ------
    DataFileError
        Naming the flag and the value, when it is not such a time.
    """
    try:
        t = datetime.fromisoformat(value or "")
    except ValueError:
        raise DataFileError("command line", flag, value, "give an ISO 8601 time") from None
    return t if t.tzinfo is not None else t.replace(tzinfo=UTC)


class ProgressLine:
    """A long command's progress on stderr: one line rewritten in place on a terminal,
    a line every 10 % otherwise (a log).

    Parameters
    ----------
    what
        What is being done ("reading history").
    """

    def __init__(self, what: str) -> None:
        self.what = what
        self.tty = sys.stderr.isatty()
        self._shown = -1

    def __call__(self, fraction: float, detail: str) -> None:
        """Say ``fraction`` (0-1) done, and ``detail`` (the tag being read)."""
        pct = int(100 * fraction)
        step = pct // (1 if self.tty else 10)
        if step != self._shown:
            self._shown = step
            line = f"{self.what}: {pct:3d} % ({detail})"
            print(
                f"\r{line:<60}" if self.tty else line, end="" if self.tty else "\n", file=sys.stderr
            )

    def close(self) -> None:
        """End the line rewritten in place."""
        if self.tty:
            print(file=sys.stderr)


def iso_window(start: str | None, end: str | None) -> tuple[datetime, datetime]:
    """``--start`` and ``--end`` as times (:func:`iso_time`), the end after the start.

    Raises
    ------
    DataFileError
        Naming the flag and the value, when a time is not one or the end is not after
        the start.
    """
    first, last = iso_time("--start", start), iso_time("--end", end)
    if last <= first:
        raise DataFileError("command line", "--end", end, "must be after --start")
    return first, last


def check_options(args: argparse.Namespace) -> None:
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
