"""The pre-test gate: gather live values and history from the DCS, run every check.

The only async part of ``agent/checks``; the checks themselves are the pure functions
beside it. The gate says NO-GO when a check FAILs, WAIT when none FAILs but a check was
skipped for too little history (the plant may be tested; the engineer knows what was not
judged), and GO otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

import numpy as np
import numpy.typing as npt

from agent.checks.compression import compression_from_data, compression_from_properties
from agent.checks.health import (
    frozen,
    in_range,
    quality,
    room_to_move,
    saturated,
    stiction_suspected,
)
from agent.checks.oscillation import oscillation
from agent.checks.result import CheckResult, Status
from agent.checks.steady import SteadyStateSettings, steady_state
from agent.dcs.client import DcsClient, Reading
from agent.dcs.loops import LoopMap
from agent.dcs.reading import UNKNOWN_NODE
from agent.errors import PlantRejectedError, UnknownNodeError
from agent.plan import ChecksPlan, Plan
from agent.records import Series, series

__all__ = ["GateReport", "run_gate"]


@dataclass(frozen=True)
class GateReport:
    """The gate's verdict.

    Attributes
    ----------
    plan
        The plan's name.
    go
        True when no check FAILed (a WAIT is a go: nothing found wrong, something unjudged).
    results
        Every check's result, in the order run.
    window_s
        The history window the checks looked at, s.
    """

    plan: str
    go: bool
    results: tuple[CheckResult, ...]
    window_s: float

    @property
    def verdict(self) -> str:
        """``NO-GO`` on a FAIL, else ``WAIT`` when a check was skipped, else ``GO``."""
        if not self.go:
            return "NO-GO"
        return "WAIT" if any(r.status is Status.SKIP for r in self.results) else "GO"

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        return {
            "plan": self.plan,
            "verdict": self.verdict,
            "window_s": self.window_s,
            "results": [r.to_dict() for r in self.results],
        }

    def table(self) -> str:
        """A readable table, the failures first."""
        order = {Status.FAIL: 0, Status.WARN: 1, Status.SKIP: 2, Status.PASS: 3}
        rows = sorted(self.results, key=lambda r: order[r.status])
        lines = [f"{self.plan}: {self.verdict} (window {self.window_s / 60:.0f} min)"]
        lines += [f"  {r.status.value:<5} {r.check:<18} {r.message}" for r in rows]
        return "\n".join(lines)


def _window(plan: Plan) -> float:
    if plan.checks.window_s is not None:
        return plan.checks.window_s
    settle = plan.settling_time_s()
    return max(600.0, settle or 0.0)


def predicted_excursion(plan: Plan, cv: str) -> float:
    """How far the test is expected to move a CV from where it is, its units.

    The PV of a loop whose SP is moved follows the SP: the amplitude. The PV a prior
    describes (``prior.pv``, default the MV's own loop's PV) when the OP is moved, with a
    self-regulating prior: ``|gain| × amplitude`` (a PRBS or GBN held long enough reaches
    it); with an integrating one, the doublets' PV margin. Several MVs add up. Any other
    CV: 0 (no model says how far it goes; its hard limits watch it).
    """
    out = 0.0
    for mv in plan.mvs:
        a = mv.signal.amplitude
        prior_pv = (mv.prior.pv if mv.prior else None) or f"{mv.tag}.PV"
        if mv.write == "SP" and cv == f"{mv.tag}.PV":
            out += a
        elif mv.write == "OP" and cv == prior_pv and mv.prior is not None:
            if mv.prior.type == "fopdt":
                out += abs(mv.prior.gain) * a
            elif mv.signal.pv_margin is not None:
                out += mv.signal.pv_margin
    return out


async def _control_error(
    dcs: DcsClient,
    loop: str,
    tag: str,
    pv: tuple[np.ndarray, np.ndarray],
    eu_range: tuple[float, float] | None,
    history: Mapping[str, Series],
) -> tuple[np.ndarray | None, float | None]:
    """SP − PV of a loop in AUTO and Hägglund's IAE limit, for the second opinion.

    ``pv`` is the PV's good samples, ``(time_s, values)`` from the window's start. The
    SP is taken as held at each PV time (the last SP stored at or before it: a set point
    is stored when it changes), PV samples before the first SP stored left out; none
    stored in the window, no control error.

    Hägglund's limit is ``2a/ω_u`` with ``a`` one percent of the PV range and, the
    ultimate frequency being unknown, ``ω_u = 2π/Ti`` from the loop's integral time.
    """
    if not tag.endswith(".PV") or eu_range is None or f"{loop}.SP" not in history:
        return None, None
    h = history[f"{loop}.SP"]
    ok = np.isfinite(h.values)
    sp_t, sp = h.time_s[ok], h.values[ok]
    if not sp.size:
        return None, None
    ti = (await dcs.read([f"{loop}.TI"]))[f"{loop}.TI"]
    if not ti.good or not ti.value > 0:
        return None, None
    pv_t, pv_x = pv
    held = np.searchsorted(sp_t, pv_t, side="right") - 1
    inside = held >= 0
    a = 0.01 * (eu_range[1] - eu_range[0])
    return sp[held[inside]] - pv_x[inside], 2.0 * a * ti.value / (2.0 * math.pi)


async def run_gate(plan: Plan, dcs: DcsClient) -> GateReport:
    """Run the gate against the plan's server.

    Parameters
    ----------
    plan
        The plan (its tags, limits and check settings).
    dcs
        A connected client.

    Raises
    ------
    UnknownNodeError
        Naming every tag of the plan the server has no node for (a plan of another
        plant): nothing is judged.
    PlantRejectedError
        When the server's live values carry neither source nor server timestamps.
    """
    window = _window(plan)
    tags = plan.recorded_tags()
    live = await dcs.read(tags)
    missing = [t for t, r in live.items() if r.status in UNKNOWN_NODE]
    if missing:
        raise UnknownNodeError(tuple(missing), live[missing[0]].status)
    # The DCS's time now, by its own clock: the source timestamps', else (a server that
    # stamps no source time) the server timestamps'.
    stamps = [r.source_time for r in live.values() if r.source_time is not None]
    stamps = stamps or [r.server_time for r in live.values() if r.server_time is not None]
    if not stamps:
        raise PlantRejectedError(
            plan.server.endpoint, "no source or server timestamps", "live read"
        )
    end = max(stamps)
    start = end - timedelta(seconds=window)
    loops = plan.loop_map()
    results = _mode_checks(plan, loops, live)
    mode_nodes = {n for t in plan.wanted_modes() for n in loops.loop(t).mode_nodes}
    analog = [t for t in tags if t not in mode_nodes]
    # Each tag's history is read once; the checks of a loop share its PV and SP.
    # On one origin (the window's start): a loop's SP is held at its PV's times.
    history = {tag: series(await dcs.history(tag, start, end), start) for tag in analog}
    for tag in analog:
        results += await _tag_checks(plan, dcs, tag, live[tag], history, (start, end))
    results += _room_checks(plan, live)
    go = not any(r.status is Status.FAIL for r in results)
    return GateReport(plan.name, go, tuple(results), window)


def _mode_checks(plan: Plan, loops: LoopMap, live: Mapping[str, Reading]) -> list[CheckResult]:
    """Modes, live: each tested loop in its MV's mode, and the loops the plan names."""
    results: list[CheckResult] = []
    for tag, mode in plan.wanted_modes().items():
        verdict = loops.judge(tag, mode, live)
        status = Status.PASS if verdict.ok else Status.FAIL
        if verdict.ok and not verdict.node:  # a hand controller: nothing to check it by
            status = Status.WARN
        shown = live[verdict.node].value if verdict.node in live else math.nan
        results.append(
            CheckResult(
                "mode",
                tag,
                status,
                shown,
                float(loops.coding.values.get(mode, math.nan)),
                "",
                f"{tag} has no mode node: the plan's {mode} cannot be checked"
                if status is Status.WARN
                else f"{tag} is in {verdict.shown}"
                + ("" if status is Status.PASS else f"; the plan needs {mode}"),
            )
        )
    return results


def _health_now(tag: str, reading: Reading, good: list[bool], c: ChecksPlan) -> CheckResult:
    """One line per tag: bad now, or how good over the window."""
    if reading.good:
        return quality(tag, good, c.max_bad_fraction)
    return CheckResult(
        "health-status", tag, Status.FAIL, 1.0, 0.0, "", f"{tag}: status {reading.status} now"
    )


async def _compression_check(
    plan: Plan, dcs: DcsClient, tag: str, t: npt.NDArray[np.float64]
) -> CheckResult:
    """Compression: what the server says, else what the data shows."""
    info = await dcs.compression(tag)
    if info.compressing is not None:
        return compression_from_properties(tag, info.compressing, info.comp_dev or 0.0)
    data = compression_from_data(tag, t, plan.scan_s)
    if data.status is Status.PASS:
        return data
    return CheckResult(
        data.check,
        tag,
        Status(plan.checks.compression_unknown),
        data.value,
        data.threshold,
        data.unit,
        data.message + " (no compression properties)",
    )


async def _tag_checks(
    plan: Plan,
    dcs: DcsClient,
    tag: str,
    reading: Reading,
    history: Mapping[str, Series],
    span: tuple[datetime, datetime],
) -> list[CheckResult]:
    """One tag's checks over the window: health, compression and, with 20 good samples,
    frozen (a PV), range, oscillation (a loop's PV, OP or SP), steady state (a tested
    loop's PV), stiction and saturation (an oscillating or any OP)."""
    c = plan.checks
    h = history[tag]
    t, x = h.time_s, h.values
    results = [_health_now(tag, reading, list(h.good), c)]
    results.append(await _compression_check(plan, dcs, tag, t))
    ok = np.isfinite(x)
    param = tag.rsplit(".", 1)[-1]
    if ok.sum() < MIN_SAMPLES:
        return results + _skipped(plan, tag, int(ok.sum()))
    xs, ts_ = x[ok], t[ok]
    if param == "PV":  # a held SP or a MAN loop's OP is meant to stand still
        still = frozen(tag, xs)
        if still.status is not Status.PASS:  # steady and quantised, or stuck?
            start, end = span
            before = series(await dcs.history(tag, start - 4 * (end - start), start)).values
            still = frozen(tag, xs, before=before, disturbance=tag in plan.dvs)
        results.append(still)
    meta = await dcs.meta(tag)
    if meta.eu_range is not None:
        results.append(in_range(tag, xs, meta.eu_range))
    dt = float(np.median(np.diff(ts_))) if len(ts_) > 1 else plan.scan_s
    if param not in ("PV", "OP", "SP"):
        return results
    loop = tag.rsplit(".", 1)[0]
    error, iae = await _control_error(dcs, loop, tag, (ts_, xs), meta.eu_range, history)
    osc = oscillation(tag, xs, dt, regularity_limit=c.regularity_limit, error=error, iae_limit=iae)
    results.append(osc)
    if param == "PV" and loop in {mv.tag for mv in plan.mvs}:
        steady = SteadyStateSettings(c.lambda1, c.lambda2, c.lambda3, c.r_steady, c.r_unsteady)
        results.append(steady_state(tag, ts_, xs, steady))
    if param == "OP" and osc.status is Status.FAIL and f"{loop}.PV" in history:
        pvx = history[f"{loop}.PV"].values
        n = min(len(pvx), len(xs))
        results.append(stiction_suspected(loop, xs[-n:], pvx[-n:]))
    if param == "OP" and meta.eu_range is not None:
        results.append(saturated(tag, xs, meta.eu_range))
    return results


MIN_SAMPLES = 20  # good samples in the window a check of the history needs


def _skipped(plan: Plan, tag: str, good: int) -> list[CheckResult]:
    """The history checks ``tag`` would have had, each SKIP: too few good samples."""
    param = tag.rsplit(".", 1)[-1]
    loop = tag.rsplit(".", 1)[0]
    names = ["health-frozen"] if param == "PV" else []
    if param in ("PV", "OP", "SP"):
        names.append("oscillation")
    if param == "PV" and loop in {mv.tag for mv in plan.mvs}:
        names.append("steady-state")
    return [
        CheckResult(
            name,
            tag,
            Status.SKIP,
            float(good),
            float(MIN_SAMPLES),
            "samples",
            f"{tag}: {name} not judged, {good} good samples in the window of the "
            f"{MIN_SAMPLES} it needs (too little history)",
        )
        for name in names
    ]


def _room_checks(plan: Plan, live: Mapping[str, Reading]) -> list[CheckResult]:
    """Room to move: each MV around its current value, each CV inside its limits."""
    results: list[CheckResult] = []
    for mv in plan.mvs:
        r = live[mv.node]
        results.append(
            room_to_move(
                mv.node, r.value if r.good else math.nan, mv.low, mv.high, mv.signal.amplitude
            )
        )
    c = plan.checks
    for cv in plan.cvs:
        r = live[cv.tag]
        margin = c.cv_margin_fraction * (cv.high - cv.low)
        results.append(
            room_to_move(
                cv.tag,
                r.value if r.good else math.nan,
                cv.low,
                cv.high,
                predicted_excursion(plan, cv.tag),
                margin,
                (cv.soft_low, cv.soft_high),
            )
        )
    return results
