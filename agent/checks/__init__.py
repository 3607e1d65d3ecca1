"""Pre-test checks: pure functions over arrays, each a PASS / WARN / FAIL with its figure.

No OPC UA here; the gatherer that feeds them from the DCS and the historian is in the
read side (``agent/dcs``).
"""

from agent.checks.compression import compression_from_data, compression_from_properties
from agent.checks.health import (
    frozen,
    in_range,
    quality,
    room_to_move,
    saturated,
    stiction_suspected,
)
from agent.checks.oscillation import Oscillation, hagglund_count, oscillation, regularity
from agent.checks.result import CheckResult, Status
from agent.checks.steady import SteadyStateSettings, r_statistic, slope_test, steady_state

__all__ = [
    "CheckResult",
    "Oscillation",
    "Status",
    "SteadyStateSettings",
    "compression_from_data",
    "compression_from_properties",
    "frozen",
    "hagglund_count",
    "in_range",
    "oscillation",
    "quality",
    "r_statistic",
    "regularity",
    "room_to_move",
    "saturated",
    "slope_test",
    "steady_state",
    "stiction_suspected",
]
