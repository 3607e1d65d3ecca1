"""The verdict of one pre-test check: PASS, WARN or FAIL, with the figure behind it."""

from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["CheckResult", "Status"]


class Status(enum.StrEnum):
    """Outcome of a check; FAIL stops the test, WARN is for the engineer to weigh, SKIP
    says it could not be judged (too little history) and makes the gate's verdict WAIT."""

    PASS = "PASS"
    WARN = "WARN"
    FAIL = "FAIL"
    SKIP = "SKIP"


@dataclass(frozen=True)
class CheckResult:
    """One check on one tag.

    Attributes
    ----------
    check
        Which check (``steady-state``, ``oscillation``, ...).
    tag
        The tag it looked at.
    status
        PASS, WARN, FAIL or SKIP.
    value
        The measured figure.
    threshold
        What it was compared with.
    unit
        Unit of both ("" when dimensionless).
    message
        A sentence an operator understands.
    """

    check: str
    tag: str
    status: Status
    value: float
    threshold: float
    unit: str
    message: str

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        out = asdict(self)
        out["status"] = self.status.value
        for key in ("value", "threshold"):  # a bad reading's NaN is JSON's null, not a crash
            if not math.isfinite(out[key]):
                out[key] = None
        return out
