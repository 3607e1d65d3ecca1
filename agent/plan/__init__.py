"""The test plan an operator approves (its models moved into this package)."""

from agent.plan.whole import (
    REFIT_BOUNDS_S,
    CvPlan,
    HeartbeatPlan,
    LoopPlan,
    MvPlan,
    Plan,
    RunPlan,
    StopPlan,
    load_plan,
    parse_plan,
)

__all__ = [
    "REFIT_BOUNDS_S",
    "CvPlan",
    "HeartbeatPlan",
    "LoopPlan",
    "MvPlan",
    "Plan",
    "RunPlan",
    "StopPlan",
    "load_plan",
    "parse_plan",
]
