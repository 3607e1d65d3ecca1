"""Test-signal design: PRBS, GBN, non-correlated steps and doublets, inside the limits.

Pure functions (numpy and scipy); every design is checked against the operator's
envelope or refused with the reason. Times in seconds, values in MV units.
"""

from agent.signals.analysis import (
    DesignReport,
    autocorrelation,
    correlation_bound,
    max_cross_correlation,
    report,
)
from agent.signals.designs import doublets, gbn, prbs, prbs_timing, steps
from agent.signals.schedule import MvEnvelope, Schedule

__all__ = [
    "DesignReport",
    "MvEnvelope",
    "Schedule",
    "autocorrelation",
    "correlation_bound",
    "doublets",
    "gbn",
    "max_cross_correlation",
    "prbs",
    "prbs_timing",
    "report",
    "steps",
]
