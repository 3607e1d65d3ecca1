"""The settings of a fit and the deadtime and lag ranges they give."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FitOptions", "search_limits"]

_THETA_CAP_S = 7200.0  # deadtimes beyond two hours are not a step test's business
_TAU_CAP_S = 86400.0


def search_limits(opts: FitOptions, duration: float) -> tuple[float, float]:
    """Largest deadtime and lag searched, s."""
    theta = opts.theta_max_s if opts.theta_max_s is not None else min(0.5 * duration, _THETA_CAP_S)
    tau = opts.tau_max_s if opts.tau_max_s is not None else min(2.0 * duration, _TAU_CAP_S)
    return theta, tau


@dataclass(frozen=True)
class FitOptions:
    """Settings of a fit; the defaults suit a step test.

    Attributes
    ----------
    theta_max_s
        Largest deadtime searched, s; default half the record, at most two hours.
    tau_max_s
        Largest lag searched, s; default twice the record, at most a day.
    scan_points
        Points of the deadtime scan over ``[0, theta_max_s]``.
    ambiguity_tolerance
        A competing deadtime whose fit is within this fraction of the best is reported.
    validation_fraction
        Share of the record held back to validate a separate fit.
    min_validation_samples
        Fewest samples held back for validation; shorter records are not validated.
    burn_in_s
        Time at the start of the record left out of the fit (the model still runs from
        the first sample). Set it to at least one deadtime when the MVs were moving just
        before the record starts (moves still in flight are not part of a state).
    """

    theta_max_s: float | None = None
    tau_max_s: float | None = None
    scan_points: int = 40
    ambiguity_tolerance: float = 0.10
    validation_fraction: float = 0.25
    min_validation_samples: int = 100
    burn_in_s: float = 0.0
