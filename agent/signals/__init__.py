"""Test-signal design: PRBS, GBN, non-correlated steps and doublets, inside the limits.

Pure functions (numpy and scipy); every design is checked against the operator's
envelope or refused with the reason, and judged by how precisely it will know the model
(:func:`precision`, :func:`recommend`). Times in seconds, values in MV units.
"""

from agent.signals.analysis import (
    DesignReport,
    autocorrelation,
    correlation_bound,
    max_cross_correlation,
    report,
)
from agent.signals.designs import doublets, gbn, prbs, prbs_timing, steps
from agent.signals.precision import Precision, precision
from agent.signals.recommend import Recommendation, recommend
from agent.signals.schedule import MvEnvelope, Schedule

__all__ = [
    "DesignReport",
    "MvEnvelope",
    "Precision",
    "Recommendation",
    "Schedule",
    "autocorrelation",
    "correlation_bound",
    "doublets",
    "gbn",
    "max_cross_correlation",
    "prbs",
    "prbs_timing",
    "precision",
    "recommend",
    "report",
    "steps",
]
