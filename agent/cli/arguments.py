"""What the subcommands share: their parsers' type, the checks of numeric options,
the default plant."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TypeAlias

from agent.errors import ConfigError
from agent.settings import Settings

__all__ = ["Subcommands", "check_options", "default_plant"]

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
