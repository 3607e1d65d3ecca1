"""Model-quality monitoring: does a model in use still hold on the latest routine data
(issue 28: models kept true)?

For one PV and the models of its inputs (each pair's current approved model), a window
of history on the scan grid is judged pair by pair:

1. **Prediction**: the PV predicted from all its inputs with the models held (gains and
   dynamics), each stretch in the models' modes a segment with its own level and initial
   state fitted, as a history fit's segments are; the prediction error's RMS is given
   against the model's noise SD.
2. **Excitation**: the pair's input moved (:func:`~agent.history.episodes.moves_of`)
   by enough to move the PV by ``move_sd`` of its noise SDs, early enough in a segment for
   the PV to answer (a deadtime and two lags before its end). A window without such a move
   says ``not excited``: it is no evidence for or against the model.
3. **Refit, one parameter at a time**: the gain the window prefers with the dynamics held
   (linear: with its standard error, widened for correlated residuals), and the deadtime
   it prefers with the lag held (a bounded search, with the error of its curvature; the
   gain, being linear, solved at each deadtime tried: held at the model's, a changed
   gain would show as a changed deadtime). The gains of the PV's other inputs the
   window excites are fitted beside them: one pair's drift is not read as another's.
4. **Judgement**: the window *differs* when the preferred gain is off the model's by more
   than ``z`` standard errors of the two together (the window's and the model's own, from
   its interval) and by more than ``min_rel`` of it; likewise for the deadtime (and more
   than a scan).

A pair's **verdict** follows its windows (:func:`agent.history.verdicts.next_state`).

The prediction is the fit's own (the structures' responses and the separable problem's
segments, :mod:`agent.identify`): no second simulator.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from agent.errors import IdentificationError
from agent.history.episodes import EpisodeOptions, moves_of
from agent.history.verdicts import DriftRule, PairState, Verdict, next_state
from agent.identify.brent import bounded_minimum
from agent.identify.models import ModelType
from agent.identify.problem import Layout, Separable
from agent.identify.structures import structure

__all__ = [
    "DriftRule",
    "PairState",
    "PathModel",
    "Verdict",
    "WindowCheck",
    "check_window",
    "next_state",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Z95 = 1.959963984540054


@dataclass(frozen=True)
class PathModel:
    """One pair's model as the catalog holds it (a ``models.json`` entry).

    Attributes
    ----------
    pv, mv
        The PV and the input (the frame's columns).
    type
        ``fopdt``, ``sopdt`` or ``integrating``.
    gain
        PV units per input unit (integrating: per second).
    deadtime_s, lag_s, lag2_s, lead_s
        Its dynamics, s.
    noise_sd
        The PV's noise SD at the fit, PV units (0: not known).
    gain_ci95, deadtime_ci95
        The fit's 95 % intervals (``None``: not given).
    """

    pv: str
    mv: str
    type: ModelType
    gain: float
    deadtime_s: float
    lag_s: float
    lag2_s: float = 0.0
    lead_s: float = 0.0
    noise_sd: float = 0.0
    gain_ci95: tuple[float, float] | None = None
    deadtime_ci95: tuple[float, float] | None = None

    @classmethod
    def from_entry(cls, entry: Mapping[str, Any]) -> PathModel:
        """The model of a ``models.json`` (or catalog) entry.

        Raises
        ------
        IdentificationError
            When the entry lacks its structure, gain or dynamics (naming which).
        """
        try:
            kind = str(entry["type"])
            if kind not in ("fopdt", "sopdt", "integrating"):
                raise IdentificationError(f"model type = {kind!r}: not one monitoring knows")
            ci = entry.get("ci95") or {}
            fit = entry.get("fit") or {}
            return cls(
                pv=str(entry["pv"]),
                mv=str(entry["mv"]),
                type=kind,  # type: ignore[arg-type]  # checked against the three above
                gain=float(entry["gain"]),
                deadtime_s=float(entry["deadtime_s"]),
                lag_s=float(entry["lag_s"]),
                lag2_s=float(entry.get("lag2_s") or 0.0),
                lead_s=float(entry.get("lead_s") or 0.0),
                noise_sd=float(fit.get("noise_sd") or 0.0),
                gain_ci95=_pair(ci.get("gain")),
                deadtime_ci95=_pair(ci.get("deadtime_s")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise IdentificationError(f"model entry: {exc!r} missing or not a number") from None

    @property
    def gain_se(self) -> float:
        """The gain's standard error at the fit (from its interval; 0 without one)."""
        return _se(self.gain_ci95)

    @property
    def deadtime_se_s(self) -> float:
        """The deadtime's standard error at the fit, s (0 without an interval)."""
        return _se(self.deadtime_ci95)

    def natural(self, deadtime_s: float | None = None) -> FloatArray:
        """Its dynamics as the fit's structures take them (θ, τ[, τ2]), s."""
        theta = self.deadtime_s if deadtime_s is None else deadtime_s
        if self.type == "sopdt":
            return np.array([theta, self.lag_s, self.lag2_s])
        return np.array([theta, self.lag_s])


def _pair(v: Any) -> tuple[float, float] | None:
    if v is None or len(v) != 2 or v[0] is None or v[1] is None:
        return None
    return float(v[0]), float(v[1])


def _se(ci: tuple[float, float] | None) -> float:
    if ci is None or not all(math.isfinite(c) for c in ci):
        return 0.0
    return abs(ci[1] - ci[0]) / (2.0 * Z95)


@dataclass(frozen=True)
class WindowCheck:
    """One window's judgement of one pair.

    Attributes
    ----------
    pv, mv
        The pair.
    start, stop
        The rows judged (after the warm-up), UTC.
    rows
        PV rows weighed (in the model's modes, good, past each segment's deadtime).
    excited
        Whether the window excites the pair; ``why`` says why not.
    moves
        The input's moves that excite it.
    effect_sd
        The largest move's effect on the PV, in the model's noise SDs (0: none).
    error_sd
        The prediction's RMS error (models held, levels and initial states fitted), in
        the model's noise SDs (``None``: no noise SD known or no rows).
    gain, gain_se
        The gain the window prefers (dynamics held) and its standard error (``None``:
        not excited).
    deadtime_s, deadtime_se_s
        The deadtime it prefers (gain and lag held) and its standard error, s.
    differs
        Whether it differs from the model (``None``: not excited).
    figure
        What differs, in words (empty when it agrees or is not excited).
    """

    pv: str
    mv: str
    start: pd.Timestamp | None
    stop: pd.Timestamp | None
    rows: int
    excited: bool
    why: str
    moves: int
    effect_sd: float
    error_sd: float | None
    gain: float | None = None
    gain_se: float | None = None
    deadtime_s: float | None = None
    deadtime_se_s: float | None = None
    differs: bool | None = None
    figure: str = ""

    def to_dict(self) -> dict[str, Any]:
        """As JSON (times ISO)."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k in ("start", "stop"):
            out[k] = None if out[k] is None else out[k].isoformat()
        return out


def _segments(usable: BoolArray) -> list[tuple[int, int]]:
    """Runs of usable rows as ``(first, past-last)``."""
    edges = np.diff(np.concatenate([[0], usable.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


@dataclass(frozen=True)
class _Laid:
    """A window laid out for the models: segments end to end, counted rows, deviations."""

    y: FloatArray
    dus: list[FloatArray]
    raw: list[FloatArray]
    starts: tuple[int, ...]
    counted: BoolArray
    times: pd.DatetimeIndex


def _laid(
    frame: pd.DataFrame,
    models: Sequence[PathModel],
    warmup_rows: int,
    in_mode: BoolArray,
    ts: float,
) -> _Laid | None:
    pv = models[0].pv
    cols = [pv, *(m.mv for m in models)]
    values = frame[cols].to_numpy(dtype=float)
    usable = in_mode & np.isfinite(values).all(axis=1)
    late = max(m.deadtime_s for m in models)
    skip = math.ceil(late / ts) + 1  # rows that answer moves before the segment
    spans = [(a, b) for a, b in _segments(usable) if b - max(a + skip, warmup_rows) >= 20]
    if not spans:
        return None
    rows = np.concatenate([np.arange(a, b) for a, b in spans])
    counted = np.concatenate([np.arange(a, b) >= max(a + skip, warmup_rows) for a, b in spans])
    starts = tuple(int(v) for v in np.cumsum([0] + [b - a for a, b in spans[:-1]]))
    raw = [values[rows, 1 + j] for j in range(len(models))]
    dus = [
        np.concatenate([values[a:b, 1 + j] - values[a, 1 + j] for a, b in spans])
        for j in range(len(models))
    ]
    times = pd.DatetimeIndex(frame["time"].to_numpy()[rows])
    return _Laid(values[rows, 0], dus, raw, starts, counted, times)


class _Window:
    """The separable problem of one window with every path's dynamics given: each path's
    response columns, the levels and initial states, solved on the counted rows."""

    def __init__(self, laid: _Laid, models: Sequence[PathModel], ts: float) -> None:
        self.laid, self.models, self.ts = laid, list(models), ts
        self.structs = [structure(m.type) for m in models]
        self.problem = Separable(
            laid.y, laid.dus, ts, self.structs, layout=Layout(laid.starts, laid.counted)
        )

    def parts(self, nats: list[FloatArray]) -> tuple[FloatArray, list[FloatArray]]:
        """The free columns (levels, initial states) and each path's response at unit
        gain (a second order's lead held), on the counted rows."""
        x, slices = self.problem.design(nats)
        rows = self.laid.counted
        responses = []
        keep = np.ones(x.shape[1], dtype=bool)
        for m, sl in zip(self.models, slices, strict=True):
            cols = x[:, sl]
            lead = m.lead_s if m.type == "sopdt" else 0.0
            responses.append(
                (cols[:, 0] + lead * cols[:, 1] if cols.shape[1] > 1 else cols[:, 0])[rows]
            )
            keep[sl] = False
        return x[rows][:, keep], responses

    def residual(
        self, nats: list[FloatArray], free_gains: Sequence[int] = ()
    ) -> tuple[FloatArray, float | None, float]:
        """The prediction error with the gains held but those of ``free_gains`` (fitted,
        with the levels and initial states), the last of these gains, and its unscaled
        variance factor (its ``(XᵀX)⁻¹`` entry; 0 when every gain is held)."""
        free, responses = self.parts(nats)
        y = self.laid.y[self.laid.counted].copy()
        for j, (m, r) in enumerate(zip(self.models, responses, strict=True)):
            if j not in free_gains:
                y -= m.gain * r
        x = np.column_stack([free, *(responses[j] for j in free_gains)])
        beta, *_ = np.linalg.lstsq(x, y, rcond=None)
        e: FloatArray = y - x @ beta
        if not free_gains:
            return e, None, 0.0
        # (XᵀX)⁻¹'s last diagonal entry is 1/R[-1,-1]² of X = QR: the last gain's column
        # beyond what the other columns explain.
        tri = np.asarray(np.linalg.qr(x, mode="r"), dtype=float)
        last = float(tri[-1, -1])
        return e, float(beta[-1]), 1.0 / last**2 if last != 0.0 else math.inf


def _residual_sd(e: FloatArray) -> float:
    """The residuals' SD, widened for their lag-1 correlation (``√((1+ρ)/(1−ρ))``, the
    effective number of samples of an AR(1) error), PV units."""
    if e.size < 3:
        return math.inf
    sd = float(np.sqrt(np.mean(e**2)))
    d = float(e @ e)
    rho = float(e[1:] @ e[:-1]) / d if d > 0 else 0.0
    rho = min(max(rho, 0.0), 0.98)
    return sd * math.sqrt((1.0 + rho) / (1.0 - rho))


@dataclass(frozen=True)
class _Answer:
    """A move of an input, where the PV starts to answer it (row), and its effect in PV
    noise SDs."""

    row: int
    answer_s: float
    effect_sd: float
    telling: bool  # in the rows judged, with a deadtime and two lags after it


def _answers(
    laid: _Laid, j: int, model: PathModel, noise: float, rule: DriftRule, ts: float
) -> list[_Answer]:
    """The moves of input ``j`` (:func:`~agent.history.episodes.moves_of`, each segment on
    its own), with where the PV answers them."""
    options = EpisodeOptions(move_sd=rule.move_sd)
    need = math.ceil((model.deadtime_s + 2.0 * model.lag_s) / ts)
    ends = (*laid.starts[1:], len(laid.y))
    out = []
    for a, b in zip(laid.starts, ends, strict=True):
        for mv in moves_of(laid.raw[j][a:b], laid.times[a:b], options):
            row = a + int(laid.times[a:b].searchsorted(mv.time))
            effect = abs(model.gain * mv.size) / noise if noise > 0 else math.inf
            telling = b - row >= need and bool(laid.counted[row])
            out.append(_Answer(row, row * ts + model.deadtime_s, effect, telling))
    return out


def _exciting(
    answers: list[list[_Answer]], j: int, model: PathModel, rule: DriftRule
) -> tuple[int, float, int]:
    """How many moves of input ``j`` excite the PV, the largest one's effect in PV noise
    SDs, and how many were left out as inseparable: the telling moves (in the rows
    judged, where the answer to one in the warm-up is partly taken by the PV's initial
    state; a deadtime and two lags before the end of their segment) big enough, whose
    answer is not within a lag of another input's (where one model's small error would
    be read as the other's)."""
    others = [
        x.answer_s
        for i, xs in enumerate(answers)
        if i != j
        for x in xs
        if x.effect_sd >= rule.move_sd
    ]
    count, largest, apart = 0, 0.0, 0
    for x in answers[j]:
        if not x.telling:
            continue
        largest = max(largest, x.effect_sd)
        if x.effect_sd < rule.move_sd:
            continue
        if any(abs(x.answer_s - t) < model.lag_s for t in others):
            apart += 1
            continue
        count += 1
    return count, largest, apart


def check_window(
    frame: pd.DataFrame,
    models: Sequence[PathModel],
    ts: float,
    *,
    warmup_rows: int = 0,
    in_mode: npt.ArrayLike | None = None,
    rule: DriftRule | None = None,
) -> tuple[WindowCheck, ...]:
    """Judge one PV's models on one window of history (see the module's description).

    Parameters
    ----------
    frame
        The window on the scan grid: a ``time`` column (UTC) and the PV's and every
        input's columns (engineering units; NaN where bad).
    models
        The PV's models, one per input (all of the same PV).
    ts
        The scan, s.
    warmup_rows
        Leading rows that drive the models (their moves are answered later) but whose PV
        is not judged: the window before the one judged, a settling time long.
    in_mode
        Per row, whether the loops the models depend on were in their modes (``None``:
        all rows); rows out of them are no data for the models.
    rule
        When a window differs (default :class:`DriftRule`).

    Returns
    -------
    tuple of WindowCheck
        One per model, in their order.

    Raises
    ------
    IdentificationError
        Models of more than one PV, or a column the frame lacks.
    """
    rule = rule or DriftRule()
    if not models:
        return ()
    if len({m.pv for m in models}) != 1:
        raise IdentificationError("check_window judges the models of one PV at a time")
    missing = [c for c in ("time", models[0].pv, *(m.mv for m in models)) if c not in frame]
    if missing:
        raise IdentificationError(f"the window has no column {missing[0]!r}")
    mode = np.ones(len(frame), dtype=bool) if in_mode is None else np.asarray(in_mode, dtype=bool)
    laid = _laid(frame, models, warmup_rows, mode, ts)
    if laid is None:
        why = "no stretch of 20 good rows in the models' modes in the window"
        return tuple(
            WindowCheck(m.pv, m.mv, None, None, 0, False, why, 0, 0.0, None) for m in models
        )
    win = _Window(laid, models, ts)
    nats = [m.natural() for m in models]
    held, _, _ = win.residual(nats)
    shown = laid.times[laid.counted]
    answers = [_answers(laid, j, m, _noise(m, held), rule, ts) for j, m in enumerate(models)]
    moved = [_exciting(answers, j, m, rule) for j, m in enumerate(models)]
    excited = [j for j, (count, _, _) in enumerate(moved) if count > 0]
    out = []
    for j, m in enumerate(models):
        count, largest, apart = moved[j]
        base = WindowCheck(
            m.pv, m.mv, shown[0], shown[-1], int(laid.counted.sum()), False, "", count, largest,
            float(np.sqrt(np.mean(held**2))) / m.noise_sd if m.noise_sd > 0 else None,
        )  # fmt: skip
        if count == 0:
            why = (
                f"{m.mv} did not move by enough to move {m.pv} by {rule.move_sd:g} noise SDs "
                "(in the rows judged, a deadtime and two lags before the end of a stretch in "
                "the model's modes)"
            )
            if apart:
                why = (
                    f"{m.mv}'s {apart} move(s) were answered within a lag of another input's: "
                    "inseparable"
                )
            out.append(replace(base, why=why))
            continue
        others = tuple(i for i in excited if i != j)
        out.append(_refit(win, j, others, nats, replace(base, excited=True), rule))
    return tuple(out)


def _noise(model: PathModel, held: FloatArray) -> float:
    """The PV's noise SD: the model's, else the prediction error's, PV units."""
    return model.noise_sd if model.noise_sd > 0 else float(np.std(held))


def _refit(
    win: _Window,
    j: int,
    others: tuple[int, ...],
    nats: list[FloatArray],
    base: WindowCheck,
    rule: DriftRule,
) -> WindowCheck:
    """The preferred gain and deadtime of path ``j``, and whether they differ; the gains
    of the ``others`` the window excites fitted beside it (a drift of one of them is not
    read as this pair's)."""
    m = win.models[j]
    e, gain, factor = win.residual(nats, (*others, j))
    assert gain is not None  # a free gain is always returned
    gain_se = _residual_sd(e) * math.sqrt(factor) if math.isfinite(factor) else math.inf
    if not Z95 * gain_se <= rule.determined_rel * abs(m.gain):
        why = (
            f"{m.mv} moved, but the window leaves its gain "
            f"±{100 * Z95 * gain_se / abs(m.gain):.3g} % (it must be within "
            f"±{100 * rule.determined_rel:g} % to judge the model)"
        )
        return replace(base, excited=False, why=why, gain=gain, gain_se=gain_se)
    theta, theta_se = _deadtime(win, j, others, nats)
    gain_off = abs(gain - m.gain)
    gain_tol = rule.z * math.hypot(gain_se, m.gain_se)
    gain_differs = gain_off > gain_tol and gain_off > rule.min_rel * abs(m.gain)
    theta_off = abs(theta - m.deadtime_s)
    theta_tol = rule.z * math.hypot(theta_se, m.deadtime_se_s)
    theta_floor = max(2.0 * win.ts, rule.min_rel * (m.deadtime_s + m.lag_s))
    theta_differs = theta_off > theta_tol and theta_off > theta_floor
    words = []
    if gain_differs:
        words.append(
            f"gain {gain:.4g} ±{gain_se:.2g} preferred, {gain / m.gain:.3g} times the model's "
            f"{m.gain:.4g}"
        )
    if theta_differs:
        words.append(
            f"deadtime {theta:.4g} ±{theta_se:.2g} s preferred, the model's {m.deadtime_s:.4g} s"
        )
    return replace(
        base,
        gain=gain,
        gain_se=gain_se,
        deadtime_s=theta,
        deadtime_se_s=theta_se,
        differs=gain_differs or theta_differs,
        figure="; ".join(words),
    )


def _deadtime(
    win: _Window, j: int, others: tuple[int, ...], nats: list[FloatArray]
) -> tuple[float, float]:
    """The deadtime path ``j``'s window prefers (its lag held; its gain, linear, and the
    ``others``' gains fitted at each deadtime tried, so a changed gain does not move the
    deadtime found), s, and its standard error from the curvature of the error's sum of
    squares there, s."""
    m = win.models[j]
    span = max(5.0 * win.ts, 0.5 * (m.deadtime_s + m.lag_s))
    lo, hi = max(0.0, m.deadtime_s - span), m.deadtime_s + span

    def errors(theta: float) -> FloatArray:
        trial = list(nats)
        trial[j] = m.natural(theta)
        return win.residual(trial, (*others, j))[0]

    def sse(theta: float) -> float:
        e = errors(theta)
        return float(e @ e)

    best = bounded_minimum(sse, lo, hi, xatol=0.05 * win.ts)
    h = win.ts
    at = max(best, h)  # a central difference, one scan each side, inside θ ≥ 0
    e_at = errors(at)
    curve = (sse(at + h) - 2.0 * float(e_at @ e_at) + sse(at - h)) / h**2
    sigma = _residual_sd(e_at)
    se = math.sqrt(2.0 * sigma**2 / curve) if curve > 0 else math.inf
    return best, se
