"""Result objects of identification: named, frozen, with ``to_dict``."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from agent.identify.models import ModelType, ProcessModel

__all__ = [
    "FitMetrics",
    "FitResult",
    "FitWarning",
    "PathResult",
    "StructureChoice",
    "finite_or_none",
]

FloatArray = npt.NDArray[np.float64]


def finite_or_none(value: float | None) -> float | None:
    """A number for JSON: ``None`` for NaN, an infinity, or no number (JSON has none)."""
    return value if value is not None and math.isfinite(value) else None


def _params(model: ProcessModel) -> dict[str, float]:
    """A model's parameters by name (those of its structure)."""
    out = {"gain": model.gain, "deadtime_s": model.deadtime_s, "lag_s": model.lag_s}
    if model.type == "sopdt":
        out |= {"lag2_s": model.lag2_s, "lead_s": model.lead_s}
    return out


@dataclass(frozen=True)
class FitWarning:
    """A cause for caution about a model: a code to act on, a sentence to read, and the
    numbers behind the sentence.

    Attributes
    ----------
    code
        ``short-data``, ``small-moves``, ``no-response``, ``mv-is-sp``,
        ``deadtime-ambiguity``, ``gain-undetermined``, ``structure-error``,
        ``correlated-mvs``, ``coloured-residuals``, ``no-confidence``, ``controlled-pv``,
        ``compressed-history``, ``feedback-deadtime`` (discovery: an OP under feedback
        fitted with no deadtime).
    message
        What it means and what to do, for the engineer.
    numbers
        The figures the message quotes, by name (units in the name: ``_s``, ``_min``).
    """

    code: str
    message: str
    numbers: Mapping[str, float] = field(default_factory=dict)

    def __str__(self) -> str:
        return f"{self.code}: {self.message}"

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON (a number that is not finite is ``null``)."""
        return {
            "code": self.code,
            "message": self.message,
            "numbers": {k: finite_or_none(float(v)) for k, v in self.numbers.items()},
        }


@dataclass(frozen=True)
class FitMetrics:
    """How well the model reproduces the data.

    Attributes
    ----------
    r2
        Coefficient of determination on the fitted data.
    fit_percent
        NRMSE fit, ``100·(1 − ‖y − ŷ‖ / ‖y − ȳ‖)``, %.
    noise_sd
        Standard deviation of the residuals, PV units.
    residual_max_acf
        Largest residual autocorrelation over lags 1-25.
    residual_white_p
        Ljung-Box p-value that the residuals are white (small: they are not).
    validation_fit_percent
        Fit % on the last part of the record, held back from a separate fit; ``None``
        when the record is too short to spare it.
    n_samples
        Samples fitted.
    """

    r2: float
    fit_percent: float
    noise_sd: float
    residual_max_acf: float
    residual_white_p: float
    validation_fit_percent: float | None
    n_samples: int


@dataclass(frozen=True)
class StructureChoice:
    """Why a structure was chosen over the other candidates.

    Attributes
    ----------
    chosen
        The structure.
    reason
        A sentence for the engineer.
    aic, bic
        Akaike's and Schwarz's (Bayesian) information criteria of each candidate fitted;
        the choice is by BIC.
    candidates
        Each candidate's fitted model (before the final fit's deadtime scan): the FOPDT
        beside a higher-order choice shows what the structure changes.
    """

    chosen: ModelType
    reason: str
    aic: Mapping[str, float]
    bic: Mapping[str, float]
    candidates: Mapping[str, ProcessModel] = field(default_factory=dict)


@dataclass(frozen=True)
class PathResult:
    """One MV → PV model with its confidence figures.

    Attributes
    ----------
    mv
        Name of the MV (or DV) column.
    model
        The fitted model.
    stderr
        Standard error of each parameter (``gain``, ``deadtime_s``, ``lag_s``, ...),
        corrected for autocorrelated residuals.
    ci95
        95 % intervals ``(low, high)`` of the same parameters.
    deadtime_profile_ci95
        95 % interval of the deadtime from its likelihood profile.
    grade
        A, B, C or D (see :func:`agent.identify.quality.grade`).
    warnings
        Causes for caution.
    alternative
        A near-equal model with another deadtime (King Fig. 2.12), when one exists.
    gain_fraction
        Dimensionless gain (fraction of PV range per fraction of MV range), when the
        ranges are known.
    parameters
        The path's estimated parameters in the fit's own parametrisation (``deadtime_s``,
        ``lag_s``[, ``lag2_s``], ``gain``[, ``gain_x_lead``]), the order of
        ``covariance``; empty for a method that gives none.
    covariance
        Their covariance (corrected for autocorrelated residuals): what the step
        response's band and the grade's dynamics term are drawn from.
    dynamics_ci95_rel
        The grade's dynamics term: the 95 % band of the step response's shape, its
        half-width integrated over time and divided by deadtime + lags, dimensionless
        (:func:`agent.identify.band.dynamics_width`; NaN for a method that gives none).
    """

    mv: str
    model: ProcessModel
    stderr: Mapping[str, float]
    ci95: Mapping[str, tuple[float, float]]
    deadtime_profile_ci95: tuple[float, float] | None
    grade: str
    warnings: tuple[FitWarning, ...] = ()
    alternative: ProcessModel | None = None
    gain_fraction: float | None = None
    parameters: tuple[str, ...] = ()
    covariance: tuple[tuple[float, ...], ...] = ()
    dynamics_ci95_rel: float = math.nan

    @property
    def gain_ci95_rel(self) -> float:
        """The gain's 95 % half-width as a fraction of the gain (``inf`` at gain 0 or an
        open side)."""
        lo, hi = self.ci95["gain"]
        half = (hi - lo) / 2.0
        gain = abs(self.model.gain)
        return half / gain if gain > 0.0 and math.isfinite(half) else math.inf


@dataclass(frozen=True)
class FitResult:
    """All paths into one PV, fitted together.

    Attributes
    ----------
    pv
        Name of the PV column.
    ts
        Sample interval, s.
    method
        ``output-error`` or the textbook method's name.
    paths
        One result per MV.
    bias
        Fitted PV at the operating point (the MVs at their first values), PV units.
    metrics
        Fit metrics.
    parameter_names
        Names of every estimated parameter, in the order of ``correlation``.
    correlation
        Parameter correlation matrix.
    warnings
        Warnings about the whole fit (correlated MVs, ...).
    choice
        Why the structure was chosen (``--model auto``), else ``None``.
    u0
        Each MV at the first fitted row (the operating point of ``bias``).
    segments
        Rows ``[start, stop)`` of the records that were fitted.
    fitted
        The model's output on those rows, end to end (each segment's bias and initial
        state included): what the residuals are taken from.
    ignored
        One flag per row of the records given: the PV there was not fitted (``None``:
        every row of the segments was).
    """

    pv: str
    ts: float
    method: str
    paths: tuple[PathResult, ...]
    bias: float
    metrics: FitMetrics
    parameter_names: tuple[str, ...] = ()
    correlation: tuple[tuple[float, ...], ...] = ()
    warnings: tuple[FitWarning, ...] = ()
    choice: StructureChoice | None = None
    u0: tuple[float, ...] = field(default=())
    segments: tuple[tuple[int, int], ...] = ()
    fitted: FloatArray | None = field(default=None, compare=False, repr=False)
    ignored: npt.NDArray[np.bool_] | None = field(default=None, compare=False, repr=False)

    def output(self, n: int) -> FloatArray:
        """The fitted output on a record of ``n`` rows: NaN outside the segments.

        Parameters
        ----------
        n
            Length of the records the fit was given.
        """
        out = np.full(n, np.nan)
        if self.fitted is None:
            return out
        at = 0
        for a, b in self.segments:
            out[a:b] = self.fitted[at : at + b - a]
            at += b - a
        return out

    def residuals(self, y: npt.ArrayLike) -> FloatArray:
        """``y`` less the fitted output, NaN where the PV was not fitted (outside the
        segments, or ignored).

        Parameters
        ----------
        y
            The PV record the fit was given.
        """
        yy = np.asarray(y, dtype=float)
        out: FloatArray = yy - self.output(len(yy))
        if self.ignored is not None:
            out[self.ignored] = np.nan
        return out

    def simulate(self, u: Sequence[npt.ArrayLike]) -> FloatArray:
        """Predicted PV for MV records ``u`` (one array per path), from the operating point.

        Parameters
        ----------
        u
            MV values (not deviations), one array per path, in path order.
        """
        if len(u) != len(self.paths):
            raise ValueError(f"need {len(self.paths)} MV records, got {len(u)}")
        total: FloatArray | None = None
        for path, ui, u0 in zip(self.paths, u, self.u0, strict=True):
            y = path.model.simulate(np.asarray(ui, dtype=float) - u0, self.ts)
            total = y if total is None else total + y
        assert total is not None  # a fit has at least one path
        return self.bias + total

    def to_dict(self) -> dict[str, Any]:
        """One entry per path in the ``models.json`` layout, plus the fit's figures."""
        models = []
        for p in self.paths:
            m = p.model
            entry: dict[str, Any] = {
                "pv": self.pv,
                "mv": p.mv,
                "type": m.type,
                "gain": m.gain,
                "deadtime_s": m.deadtime_s,
                "lag_s": m.lag_s,
            }
            if m.type == "sopdt":
                entry["lag2_s"] = m.lag2_s
                entry["lead_s"] = m.lead_s
            entry.update(
                {
                    "gain_fraction": p.gain_fraction,
                    # an open side (a gain the record cannot bound) is null
                    "ci95": {
                        k: [finite_or_none(a), finite_or_none(b)] for k, (a, b) in p.ci95.items()
                    },
                    "stderr": dict(p.stderr),
                    "deadtime_profile_ci95": (
                        list(p.deadtime_profile_ci95) if p.deadtime_profile_ci95 else None
                    ),
                    "grade": p.grade,
                    "gain_ci95_rel": finite_or_none(p.gain_ci95_rel),
                    "dynamics_ci95_rel": finite_or_none(p.dynamics_ci95_rel),
                    "warnings": [w.to_dict() for w in (*p.warnings, *self.warnings)],
                    "alternative": p.alternative.to_dict() if p.alternative else None,
                    # what the step response's band is drawn from, anywhere the entry goes
                    "covariance": {
                        "parameters": list(p.parameters),
                        "matrix": [[finite_or_none(v) for v in row] for row in p.covariance],
                    },
                    "method": self.method,
                    "fit": {
                        "r2": self.metrics.r2,
                        "fit_percent": self.metrics.fit_percent,
                        "validation_fit_percent": self.metrics.validation_fit_percent,
                        "noise_sd": self.metrics.noise_sd,
                        "residual_white_p": self.metrics.residual_white_p,
                        "n_samples": self.metrics.n_samples,
                        "ts_s": self.ts,
                    },
                }
            )
            if self.choice is not None:
                entry["structure"] = {
                    "chosen": self.choice.chosen,
                    "reason": self.choice.reason,
                    "aic": dict(self.choice.aic),
                    "bic": dict(self.choice.bic),
                    "candidates": {kind: _params(m) for kind, m in self.choice.candidates.items()},
                }
            models.append(entry)
        return {"models": models}
