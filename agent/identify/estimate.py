"""Output-error identification of FOPDT, second-order and integrating models.

The fit, for one PV against one or more MVs (MISO: each path its own model, fitted
jointly; recorded DVs are paths like any other):

1. **Initial guess** from an ARX regression scanned over whole-sample delays (King eq.
   2.19), per path. ARX alone is biased by output noise: it is only the start.
2. **Output-error nonlinear least squares** (``scipy.optimize.least_squares``) on the
   exact sampled model (:mod:`agent.lti`), continuous in the deadtime. The problem is
   separable: gains, bias, the initial state (so a test that did not start at steady
   state still fits, provided the MVs were constant for one deadtime before the record
   starts, or ``burn_in_s`` leaves that part out) and, for integrating paths, the
   initial ramp (the balance point, King eq. 2.52-2.58) are solved by linear least
   squares inside every residual; only the dynamics are searched (variable projection).
3. **Deadtime scan**: the profile of the fit over the whole deadtime range, to catch a
   better minimum the gradient missed and to report a near-equal competitor (King Fig.
   2.12: regular steps fit Kp = +1, θ = 3 min and Kp = −1, θ = 33 min almost equally).
4. **How sure**: covariance from the Jacobian, corrected for autocorrelated residuals
   (:func:`agent.identify.quality.hac_covariance`); 95 % intervals; a profile interval for
   each deadtime; metrics; validation on the last quarter when the record allows; a grade.

Closed-loop data fit the same way: the model is PV against the controller output (OP),
never PV against SP.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from agent.errors import IdentificationError
from agent.identify.choice import (
    STRUCTURE_CHECK_WHITE_P,
    choose,
    choose_miso,
    richer_checked,
    structure_checked,
)
from agent.identify.figures import fit_result
from agent.identify.models import ModelType
from agent.identify.options import FitOptions
from agent.identify.problem import Layout
from agent.identify.results import FitResult, StructureChoice
from agent.identify.search import Fitted, fit_structures
from agent.identify.structures import Structure, structure

__all__ = ["MAX_MAGNITUDE", "fit"]

FloatArray = npt.NDArray[np.float64]
ModelChoice = Literal["auto", "fopdt", "sopdt", "integrating"]

# Largest magnitude of a record value, in engineering units. No instrument reads beyond
# it, and it stays far below where the fit's sums of squares and the trust-region steps
# overflow (from about 1e40 on a few hundred samples): a value beyond it is a unit or
# export error, and the fit would only turn it into an overflow.
MAX_MAGNITUDE = 1e15


def _check_magnitude(what: str, record: FloatArray) -> None:
    """Refuse a finite record holding a value beyond :data:`MAX_MAGNITUDE`."""
    k = int(np.argmax(np.abs(record)))
    if abs(record[k]) > MAX_MAGNITUDE:
        raise IdentificationError(
            f"{what} sample {k} is {record[k]:g}, beyond ±{MAX_MAGNITUDE:g}: not a value in "
            "engineering units (a unit or export error?), and the fit would overflow"
        )


def fit(
    y: npt.ArrayLike,
    inputs: Mapping[str, npt.ArrayLike],
    ts: float,
    *,
    model: ModelChoice | Sequence[ModelType] = "auto",
    pv: str = "pv",
    ranges: Mapping[str, tuple[float, float]] | None = None,
    options: FitOptions | None = None,
    segments: Sequence[tuple[int, int]] | None = None,
    ignore: npt.ArrayLike | None = None,
    warm: FitResult | None = None,
) -> FitResult:
    """Fit the models of one PV against one or more MVs.

    Parameters
    ----------
    y
        PV record, PV units, one value per sample, shape ``(N,)``.
    inputs
        ``{name: record}`` of the MVs (and DVs), same length; with several, the paths
        are fitted jointly (MISO).
    ts
        Sample interval, s.
    model
        ``auto`` (choose by BIC among FOPDT, integrating and second order with lead for
        one MV; FOPDT or integrating per path for several), one structure for every path,
        or a sequence of one structure per path.
    pv
        Name of the PV, for the result.
    ranges
        Instrument ranges ``{name: (low, high)}`` of the PV and MVs, for dimensionless
        gains (King eq. 2.2).
    options
        Search and reporting settings.
    segments
        Rows ``[start, stop)`` of the records to fit, in order and apart (default: all):
        each segment has its own bias and initial state, and the MVs' responses start
        from rest at its first row — several good stretches of one record (around a gap,
        a bad value or a mode change) or several records end to end are fitted as one.
        Rows outside them may hold NaN.
    ignore
        One flag per sample: the PV of a flagged sample is not fitted (a bad value, or a
        PV still answering moves made before its segment's start), though the MVs there
        drive the model; it may hold NaN.
    warm
        A fit of (the first part of) the same record, of the same MVs in the same order:
        its structures are kept and its dynamics are the start, so neither the structure
        search, the ARX start nor the deadtime scan is redone (a refit while the test
        runs). Its ``choice`` is carried over; a deadtime ambiguity is not looked for
        again. A fit of other MVs, or of another structure than ``model`` asks for, is
        no start: the fit is then cold.

    Returns
    -------
    FitResult
        The models, their intervals, metrics, grade and warnings.

    Raises
    ------
    IdentificationError
        When the records are too short, of unequal length, not finite, hold a value beyond
        ±:data:`MAX_MAGNITUDE`, or an MV never moves.

    References
    ----------
    Golub, G. and Pereyra, V. (1973), "The differentiation of pseudo-inverses and
    nonlinear least squares problems whose variables separate", SIAM J. Numer. Anal. 10.
    King, M. (2016), *Process Control: A Practical Approach*, 2nd ed., ch. 2.
    """
    opts = options or FitOptions()
    rec = _prepared(y, inputs, ts, pv, segments, ignore)
    names, yy, dus, layout = rec.names, rec.y, rec.dus, rec.layout
    start = _warm_start(warm, names, model)
    structs, choice, fitted = _structures(rec, ts, model, opts, start, warm)
    if fitted is None:
        fitted = fit_structures(yy, dus, ts, structs, opts, scan=True, layout=layout)
    prob, nats, sse, scans = fitted
    result = fit_result(prob, nats, sse, scans, names, pv, ranges or {}, opts, choice)
    forced = isinstance(model, str) and model != "auto" and len(names) == 1
    if forced and start is None and result.metrics.residual_white_p < STRUCTURE_CHECK_WHITE_P:
        # Residuals the forced structure leaves white hold nothing another structure
        # could explain; coloured ones may (and the candidates cost several fits).
        result = structure_checked(result, choose(yy, dus, ts, opts, layout, scan=False)[1])
    elif start is None:  # the structure chosen: checked against the richer one beside it
        result = richer_checked(result, choice, yy, dus, opts, layout)
    return replace(
        result,
        u0=tuple(float(u[rec.spans[0][0]]) for u in rec.u_all),
        segments=tuple(rec.spans),
        ignored=rec.skip if ignore is not None else None,
    )


@dataclass(frozen=True)
class _Records:
    """The records of a fit, checked and laid out: the segments end to end.

    Attributes
    ----------
    names
        The MVs, in the order of ``inputs``.
    u_all
        Each MV's whole record, MV units.
    spans
        The rows ``[start, stop)`` fitted, checked.
    skip
        One flag per sample of the whole record: its PV is not fitted.
    y
        The PV on the fitted rows, end to end, with the rows not fitted bridged, PV units.
    dus
        Each MV's deviation from its value at its segment's start, end to end.
    layout
        Where the segments start and which rows are weighed.
    """

    names: list[str]
    u_all: list[FloatArray]
    spans: list[tuple[int, int]]
    skip: npt.NDArray[np.bool_]
    y: FloatArray
    dus: list[FloatArray]
    layout: Layout


def _prepared(
    y: npt.ArrayLike,
    inputs: Mapping[str, npt.ArrayLike],
    ts: float,
    pv: str,
    segments: Sequence[tuple[int, int]] | None,
    ignore: npt.ArrayLike | None,
) -> _Records:
    """:func:`fit`'s records checked (raising :class:`IdentificationError` as it says) and
    laid out for the fit."""
    y_all = np.asarray(y, dtype=float)
    names = list(inputs)
    if not names:
        raise IdentificationError("at least one MV is needed")
    u_all = [np.asarray(inputs[n], dtype=float) for n in names]
    if y_all.ndim != 1 or any(u.shape != y_all.shape for u in u_all):
        raise IdentificationError("the PV and every MV must be 1-D records of the same length")
    spans = _segments(segments, len(y_all))
    skip = np.zeros(len(y_all), dtype=bool) if ignore is None else np.asarray(ignore, dtype=bool)
    if skip.shape != y_all.shape:
        raise IdentificationError("ignore must be one flag per sample of the records")
    counted = np.concatenate([~skip[a:b] for a, b in spans])
    yy = np.concatenate([y_all[a:b] for a, b in spans])
    us = [np.concatenate([u[a:b] for a, b in spans]) for u in u_all]
    if int(counted.sum()) < 20:
        raise IdentificationError(
            f"{int(counted.sum())} samples are too few to fit a model (need 20)"
        )
    if not (np.all(np.isfinite(yy[counted])) and all(np.all(np.isfinite(u)) for u in us)):
        raise IdentificationError("the records contain NaN or infinite values; drop or fill them")
    _check_magnitude(f"PV {pv!r}", yy[counted])
    for n, u in zip(names, us, strict=True):
        _check_magnitude(f"MV {n!r}", u)
    if not (math.isfinite(ts) and ts > 0):
        raise IdentificationError(f"the sample interval must be > 0 s, got {ts!r}")
    starts = tuple(int(v) for v in np.cumsum([0] + [b - a for a, b in spans[:-1]]))
    layout = Layout(starts, None if counted.all() else counted)
    if layout.counted is not None:
        # A PV not fitted weighs nothing, but the starting guesses (ARX regressions) read
        # every row: they see it bridged.
        k = np.arange(len(yy))
        yy = np.interp(k, k[counted], yy[counted])
    # Each segment's MV deviations from its own first value: its responses start there.
    dus = [np.concatenate([u_all[j][a:b] - u_all[j][a] for a, b in spans]) for j in range(len(us))]
    for n, du in zip(names, dus, strict=True):
        if not np.any(du != 0.0):
            raise IdentificationError(f"MV {n!r} never moves: nothing to identify")
    return _Records(names, u_all, spans, skip, yy, dus, layout)


def _structures(
    rec: _Records,
    ts: float,
    model: ModelChoice | Sequence[ModelType],
    opts: FitOptions,
    start: list[tuple[ModelType, FloatArray]] | None,
    warm: FitResult | None,
) -> tuple[list[Structure], StructureChoice | None, Fitted | None]:
    """Each path's structure as ``model`` asks (chosen, for ``auto``), the choice made, and
    the fit when the choice already made it (or when ``start`` warm-starts it)."""
    names, yy, dus, layout = rec.names, rec.y, rec.dus, rec.layout
    choice: StructureChoice | None = None
    fitted: Fitted | None = None
    if start is not None and warm is not None:
        structs = [structure(kind) for kind, _ in start]
        fitted = fit_structures(
            yy, dus, ts, structs, opts, scan=False, layout=layout, start=[n for _, n in start]
        )
        choice = warm.choice
    elif isinstance(model, str) and model == "auto":
        if len(names) == 1:
            structs, choice, fitted = choose(yy, dus, ts, opts, layout)
        else:
            structs, fitted = choose_miso(yy, dus, ts, opts, layout)
    elif isinstance(model, str):
        structs = [structure(model)] * len(names)  # type: ignore[arg-type]  # a ModelType here
    else:
        if len(model) != len(names):
            raise IdentificationError(f"{len(model)} structures given for {len(names)} MVs")
        structs = [structure(k) for k in model]
    return structs, choice, fitted


def _warm_start(
    warm: FitResult | None, names: list[str], model: ModelChoice | Sequence[ModelType]
) -> list[tuple[ModelType, FloatArray]] | None:
    """Each path's structure and dynamics from ``warm``, when it is a start for this fit:
    the same MVs in the same order, and the structures ``model`` asks for."""
    if warm is None or [p.mv for p in warm.paths] != names:
        return None
    kinds = [p.model.type for p in warm.paths]
    if isinstance(model, str):
        if model != "auto" and any(k != model for k in kinds):
            return None
    elif list(model) != kinds:
        return None
    out: list[tuple[ModelType, FloatArray]] = []
    for p in warm.paths:
        m = p.model
        nat = [m.deadtime_s, m.lag_s] + ([m.lag2_s] if m.type == "sopdt" else [])
        out.append((m.type, np.asarray(nat, dtype=float)))
    return out


def _segments(segments: Sequence[tuple[int, int]] | None, n: int) -> list[tuple[int, int]]:
    """The rows to fit, checked: in order, apart, inside the record, none empty."""
    if segments is None:
        return [(0, n)]
    spans = [(int(a), int(b)) for a, b in segments]
    if not spans:
        raise IdentificationError("no segment of the record to fit")
    last = 0
    for a, b in spans:
        if not 0 <= a < b <= n or a < last:
            raise IdentificationError(
                f"segment rows [{a}, {b}) must lie in [0, {n}), in order and apart"
            )
        last = b
    return spans
