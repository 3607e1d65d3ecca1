"""How a run goes: what ends it early, how long the way back may take, what it records
around the test (:class:`RunPlan`), the DCS watchdog it refreshes (:class:`HeartbeatPlan`),
and the pre-test gate's settings (:class:`ChecksPlan`)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from agent.plan.fields import NonNegative, Positive, Strict
from agent.plan.server import ConnectionPlan

__all__ = ["ChecksPlan", "HeartbeatPlan", "RunPlan"]


class ChecksPlan(Strict):
    """Settings of the pre-test gate, with sensible defaults."""

    window_s: Positive | None = Field(
        default=None, description="steady-state and oscillation window; default the settling time"
    )
    lambda1: Annotated[float, Field(gt=0.0, le=1.0)] = 0.2
    lambda2: Annotated[float, Field(gt=0.0, le=1.0)] = 0.1
    lambda3: Annotated[float, Field(gt=0.0, le=1.0)] = 0.1
    r_steady: Positive = 2.0
    r_unsteady: Positive = 2.5
    regularity_limit: Positive = 1.0
    compression_unknown: Literal["WARN", "FAIL"] = "FAIL"
    cv_margin_fraction: Annotated[float, Field(ge=0.0, lt=0.5)] = 0.05
    max_bad_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0


class HeartbeatPlan(Strict):
    """The DCS watchdog the agent refreshes, so the DCS can shed it if the agent dies.

    Before arming it the agent makes sure nobody else has: with ``state_node`` it reads
    that node and refuses while it shows one of ``armed_states``; without, it refuses
    while the counter is not 0 (the agent writes 0 when it disarms).
    """

    node: str = Field(description="the counter written, e.g. WATCHDOG.COUNT")
    interval_s: Positive = 10.0
    state_node: str | None = Field(
        default=None, description="the watchdog's state, read before arming, e.g. WATCHDOG.STATE"
    )
    armed_states: list[int] = Field(
        default_factory=lambda: [1], description="values of state_node that mean armed"
    )


class RunPlan(Strict):
    """What ends a run early, and how long the way back may take."""

    bad_scans: Annotated[int, Field(ge=1)] = Field(
        default=3, description="consecutive scans of Bad quality on an MV, CV or mode that abort"
    )
    frozen_s: Positive = Field(
        default=600.0, description="a CV that has not changed at all for this long aborts, s"
    )
    connection_lost_s: Positive = Field(
        default=30.0,
        description="a connection lost (or every scan read refused) for longer than this aborts, s",
    )
    return_timeout_s: Positive = Field(
        default=120.0, description="wall-clock bound of the return to the initial values, s"
    )
    baseline_s: NonNegative | None = Field(
        default=None,
        description=(
            "scans recorded before the first move, s (the state before the test, in the "
            "data and in the fit); default one settling time of the priors"
        ),
    )
    after_s: NonNegative | None = Field(
        default=None,
        description=(
            "scans recorded after a complete test's return, s (the last moves settling, "
            "in the data and in the fit); default one settling time of the priors"
        ),
    )
    ramp_return: bool = Field(
        default=True,
        description="return in steps of max_move one scan apart (else the steps back to back)",
    )
    heartbeat: HeartbeatPlan | None = None
    connection: ConnectionPlan = Field(default_factory=ConnectionPlan)
