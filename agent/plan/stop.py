"""When a test may end before its planned end, the models good enough
(:class:`StopPlan`, the plan's ``stop_when``), and the default refit interval's bounds."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from agent.plan.fields import NonNegative, Positive, Strict

__all__ = ["REFIT_BOUNDS_S", "StopPlan"]

#: The default refit interval's bounds, s: a third of the priors' settling time, within
#: them (a refit's verdict is applied a minute after its data are taken).
REFIT_BOUNDS_S = (60.0, 300.0)


class StopPlan(Strict):
    """When a test may end before its planned end: the models good enough.

    The run refits the data so far every ``refit_every_s`` of plant time
    (:meth:`Plan.refit_interval_s`); once every CV/MV pair's gain and dynamics are known
    to the relative 95 % half-widths asked (and the test has run ``min_duration_s`` and
    one full signal period, and the record holds one settling time of each pair), it
    ends DONE as after a complete test, ``ended: sufficient``. With ``count_return``
    (the default) "known" and "the record" are of what the test will leave once its MVs
    are back and the plant has settled, as the final fit sees it: the return is the
    last step of the test.
    """

    gain_ci95_rel: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        description="largest 95 % half-width of each gain, as a fraction of the gain"
    )
    dynamics_ci95_rel: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        default=0.25,
        description="largest 95 % half-width of each step response's shape, as a fraction "
        "of deadtime + lags (the grade's dynamics term)",
    )
    min_duration_s: NonNegative = Field(
        default=0.0, description="the test runs at least this long from its first move, s"
    )
    max_duration_s: Positive | None = Field(
        default=None,
        description="when the planned end comes and the target is not met, the test goes "
        "on (its signal repeated) up to this long in all, s, as the plan's max_duration_s "
        "counts (default: no extension)",
    )
    refit_every_s: Positive | None = Field(
        default=None,
        description="plant time between refits of the data so far, s (default: a third of "
        "the priors' settling time, within 1 .. 5 min; 5 min without a prior)",
    )
    count_return: bool = Field(
        default=True,
        description="judge the record the test will leave: the data so far, then each MV "
        "written as its OP back at its value before the test and the settle recorded "
        "after it (run.after_s), whose information is predicted from the current model "
        "(the Cramér-Rao bound) and whose length counts toward the settling-time rule; "
        "the return is counted on only for a pair whose present intervals are within "
        "twice the target (false: the data so far alone)",
    )
