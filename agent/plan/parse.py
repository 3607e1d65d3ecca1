"""A plan read from YAML: validated into a :class:`~agent.plan.whole.Plan`, one
message per bad field (name, value, why)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from agent.errors import PlanError
from agent.plan.whole import Plan
from agent.yamlfile import load_model, parse_model

__all__ = ["load_plan", "parse_plan"]


def parse_plan(data: Any, source: str = "<plan>") -> Plan:
    """Validate a plan already loaded from YAML.

    Raises
    ------
    PlanError
        Naming the first bad field, its value and why.
    """
    return parse_model(data, Plan, PlanError, source, "a plan")


def load_plan(path: Path | str) -> Plan:
    """Read and validate a plan file (``config/plans/*.yaml``).

    Raises
    ------
    PlanError
        When the file is missing, not YAML, or not a valid plan.
    """
    return load_model(path, Plan, PlanError, "a plan")
