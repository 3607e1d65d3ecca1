"""Models from routine operation: a plan's pairs found in months of history and fitted
over the episodes that can identify them (``stepagent discover``, issue 28).

The window is read a chunk at a time through OPC UA Historical Access (each chunk on
the scan grid, as :func:`~agent.history.window.read_history` reads it), and searched for
episodes (:mod:`agent.history.episodes`) with the rows where a loop the plan depends on
was out of its mode refused; memory is a chunk's, whatever the window's length. Each
pair is then fitted over its kept episodes alone, read again as the windows of one fit
(:func:`~agent.history.window.fit_history`: each episode a segment with its own initial
state), into a directory of its own. ``discover.json`` says, for every pair, what was
kept, what was refused and why, and the model found, or why none could be.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Sequence
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

from agent.dcs.client import DcsClient
from agent.errors import DataFileError
from agent.history.episodes import (
    Episode,
    EpisodeOptions,
    Episodes,
    EpisodeSearch,
    Move,
    PairSpec,
    Refusal,
)
from agent.history.excitation import excitation
from agent.history.window import (
    HISTORY_CHUNK_ROWS,
    History,
    Progress,
    ServedHistory,
    TagFacts,
    mode_rows,
)
from agent.identify import FitWarning
from agent.logs import get_logger
from agent.plan import Plan
from agent.records import MAX_SEGMENTS, TimeSlice

__all__ = [
    "DISCOVER_FILE",
    "discover",
    "discovery_pairs",
    "feedback_checked",
    "fit_windows",
    "fitted_episodes",
]

_log = get_logger(__name__)

#: The file a discovery writes in its directory: every pair's episodes and model.
DISCOVER_FILE = "discover.json"


def discovery_pairs(plan: Plan, pvs: Sequence[str] = (), mvs: Sequence[str] = ()) -> list[PairSpec]:
    """Every CV of the plan against each of its inputs (the MVs' OPs and the DVs),
    narrowed to ``pvs`` and ``mvs`` when given; each with its settle time from its
    MV's prior (deadtime and four lags), a DV's from the longest prior's.

    An MV the plan moves by its SP (a loop kept in AUTO) is still fitted by its OP, as a
    closed-loop test is: its OP's moves are then its controller's, and the pair has the
    loop's SP as ``feedback_of`` and its PV as ``feedback_pv`` — an episode of it needs an
    external cause (:meth:`~agent.history.episodes.PairSpec.causes`: a step of that SP,
    or of one of the PV's other inputs when the PV is the loop's own), never the
    controller's answer to the PV's own noise.

    Raises
    ------
    DataFileError
        When ``pvs`` or ``mvs`` names a tag the plan does not have.
    """
    settle = {f"{mv.tag}.OP": _settle_s(mv.prior) for mv in plan.mvs}
    longest = max([*settle.values(), 0.0]) or 20.0 * plan.scan_s
    inputs = list(settle) + list(plan.dvs)
    outputs = [cv.tag for cv in plan.cvs]
    for asked, known, flag in ((pvs, outputs, "--pv"), (mvs, inputs, "--mv")):
        unknown = [t for t in asked if t not in known]
        if unknown:
            raise DataFileError(
                "command line", flag, unknown[0], f"not in the plan (it has {known})"
            )
    chosen_pvs = [p for p in outputs if not pvs or p in pvs]
    chosen_mvs = [m for m in inputs if not mvs or m in mvs]
    under_control = {f"{mv.tag}.OP": mv.tag for mv in plan.mvs if mv.write == "SP"}
    return [
        PairSpec(
            pv,
            mv,
            tuple(i for i in inputs if i != mv),
            settle.get(mv) or longest,
            feedback_of=f"{under_control[mv]}.SP" if mv in under_control else None,
            feedback_pv=f"{under_control[mv]}.PV" if mv in under_control else None,
        )
        for pv in chosen_pvs
        for mv in chosen_mvs
        if pv != mv
    ]


def _settle_s(prior: Any) -> float:
    return 0.0 if prior is None else float(prior.deadtime_s) + 4.0 * float(prior.lag_s)


async def discover(
    plan: Plan,
    dcs: DcsClient | None,
    start: datetime,
    end: datetime,
    out: Path,
    *,
    pvs: Sequence[str] = (),
    mvs: Sequence[str] = (),
    options: EpisodeOptions | None = None,
    chunk_s: float | None = None,
    progress: Progress | None = None,
    plan_file: str = "PLAN",
    history: History | None = None,
) -> dict[str, Any]:
    """Find the plan's identifiable episodes over ``[start, end]`` and fit each pair over
    its own, writing ``discover.json`` and one fit directory per pair into ``out``.

    Parameters
    ----------
    plan
        The plan: its tags, loops, modes, scan and priors (it is not run).
    dcs
        A connected client (``None`` with ``history``).
    start, end
        The window (UTC).
    out
        The discovery's directory (created).
    pvs, mvs
        Only these CVs and inputs (empty: all the plan's).
    options
        How moves and episodes are told apart.
    chunk_s
        Plant time per chunk read, s (default: :data:`HISTORY_CHUNK_ROWS` scans).
    progress
        Called with the fraction of the window searched and what is being done.
    plan_file
        The plan's file, as the command that would design a test names it.
    history
        Where the history is read and fitted (default: the client's server,
        :class:`~agent.history.window.ServedHistory`).

    Returns
    -------
    dict
        The ``discover.json`` document.
    """
    if end <= start:
        raise DataFileError("history", "--end", end.isoformat(), "must be after --start")
    if history is None:
        if dcs is None:
            raise ValueError("discover needs a client or a history")
        history = ServedHistory(plan, dcs, TagFacts(dcs))  # each tag's settings read once
    pairs = discovery_pairs(plan, pvs, mvs)
    step = chunk_s or HISTORY_CHUNK_ROWS * plan.scan_s
    edges = [
        start + timedelta(seconds=k * step)
        for k in range(math.ceil((end - start).total_seconds() / step))
    ]
    search = EpisodeSearch(pairs, plan.scan_s, lambda f: mode_rows(plan, f), options)
    for k, a in enumerate(edges):  # one chunk in memory at a time
        b = min(a + timedelta(seconds=step - plan.scan_s), end)
        part = await history.read(a, b)
        if part.compressed:
            tag, why = next(iter(part.compressed.items()))
            raise DataFileError("history", tag, None, f"{why}: no episode can be judged on it")
        search.feed(part.frame, last=k == len(edges) - 1)
        if progress is not None:
            progress((k + 1) / len(edges), "searching for episodes")
    return await _fit_pairs(plan, history, pairs, search.result(), out, (start, end), plan_file)


async def _fit_pairs(
    plan: Plan,
    history: History,
    pairs: Sequence[PairSpec],
    found: Episodes,
    out: Path,
    window: tuple[datetime, datetime],
    plan_file: str,
) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "plan": plan.name,
        "window": {"start": window[0].isoformat(), "end": window[1].isoformat()},
        "source": "history",
        "pairs": [],
    }
    done: _Fits = {}
    for pair in pairs:
        kept = [e for e in found.kept if (e.pv, e.mv) == (pair.pv, pair.mv)]
        refused = [r for r in found.refused if (r.pv, r.mv) == (pair.pv, pair.mv)]
        quiet = [u for u in found.unexcited if (u.pv, u.mv) == (pair.pv, pair.mv)]
        entry: dict[str, Any] = {
            "pv": pair.pv,
            "mv": pair.mv,
            "kept": [_episode(e) for e in kept],
            "refused": [_refusal(r) for r in refused],
        }
        if quiet:
            entry["not_identifiable"] = quiet[0].why
        elif not kept:
            entry["not_identifiable"] = "every stretch where it moved was refused (see refused)"
        else:
            pins = _pinning(pair, pairs, kept, found.kept)
            own = fitted_episodes(kept, MAX_SEGMENTS - min(len(pins), MAX_SEGMENTS // 2))
            pinned = fitted_episodes(pins, MAX_SEGMENTS - len(own))
            fitted = sorted([*own, *pinned], key=lambda e: e.start)
            if len(own) < len(kept):
                entry["fitted_over"] = (
                    f"the {len(own)} longest of its {len(kept)} episodes (one fit takes at "
                    f"most {MAX_SEGMENTS} segments)"
                )
            if pinned:
                entry["pinned_by"] = (
                    f"{len(pinned)} closed-loop episodes of "
                    f"{', '.join(sorted({e.mv for e in pinned}))}, moved by its SP there: "
                    "they tell its path apart from this one's, which it answers"
                )
            model, entry["fit"] = await _fit_pair(history, pair, fitted, out, done)
            entry["model"] = None if model is None else feedback_checked(model, pair, plan.scan_s)
            if entry["model"] is not None:  # of its own episodes the fit took, as its intervals
                entry["excitation"] = excitation(
                    own, entry["model"], plan.scan_s, plan_file, kept=len(kept)
                )
        doc["pairs"].append(entry)
    await asyncio.to_thread(_write, out, doc)
    _log.info("discovered", plan=plan.name, pairs=len(pairs), episodes=len(found.kept))
    return doc


def feedback_checked(model: dict[str, Any], pair: PairSpec, scan_s: float) -> dict[str, Any]:
    """A closed-loop pair's model (as ``models.json`` has it) whose deadtime is under a
    scan, graded D with why: its controller answers the PV within the scan, and a fit
    with no deadtime can take that answer (the OP moving with the PV it answers) for
    the process. Seen on the heater's O2 loop, its damper's episodes caused by feed steps
    that reach the O2 only through another loop's fuel: -0.185 %/% at 0 s, for 0.08 at
    20 s, graded A. Any other model is returned as it is."""
    theta = model.get("deadtime_s")
    if pair.feedback_of is None or theta is None or float(theta) >= scan_s:
        return model
    warning = FitWarning(
        "feedback-deadtime",
        f"{pair.mv} is moved by its controller and the deadtime found is {float(theta):.3g} "
        f"s, under the {scan_s:g} s scan: the fit may have taken the controller's answer "
        f"to {pair.pv} for the process; a step of {pair.feedback_of}, or a test, would "
        "tell them apart",
        {"deadtime_s": float(theta), "scan_s": scan_s},
    )
    return {**model, "grade": "D", "warnings": [*model.get("warnings", []), warning.to_dict()]}


def _pinning(
    pair: PairSpec, pairs: Sequence[PairSpec], kept: Sequence[Episode], found: Sequence[Episode]
) -> list[Episode]:
    """The closed-loop episodes of each OP under feedback that moved beside ``pair``'s
    input (a DV whose steps the controller answers): in ``pair``'s own episodes the OP
    moves only with the DV, so its path and the DV's are told apart by the episodes
    where its SP moved it, fitted with them (the heater's feed alone: the OP's gain 7.2
    [4.1, 10.3], the feed's -3.5 against -0.5)."""
    if pair.feedback_of is not None:
        return []
    beside = {i for e in kept for i in e.with_inputs}
    under = {p.mv for p in pairs if p.pv == pair.pv and p.feedback_of and p.mv in beside}
    return [e for e in found if e.pv == pair.pv and e.mv in under and e not in kept]


def fitted_episodes(kept: Sequence[Episode], limit: int = MAX_SEGMENTS) -> list[Episode]:
    """The episodes a pair's fit takes, in time order: all of them, or ``limit`` of them
    (by default :data:`~agent.records.MAX_SEGMENTS`, the segments the fit would keep of
    them all: each kept episode is one good stretch): those in which no other input
    moved first, then the longest (the earlier of equal ones). Only those are read
    again: the rest would be rows read, joined and carried through every step of the fit
    for nothing.

    An episode where another input moved brings that input's path into the fit, to be
    told from the few of them it moved in; so determined, it can take part of this
    pair's response. The heater's month: of TIC-101.OP's twenty longest episodes, the
    one where the feed stepped brought the feed in, its path (from that one step, its
    lag at the search's bound of 5,388 s) took a slow part of the OP's, and the OP's gain
    came out 1.561 [1.539, 1.584] for 1.599, graded A; from twenty without it, 1.587
    [1.578, open] (a slow mode with a larger gain fits as well: graded D) and the
    deadtime 270.1 s for 269.4, where it was 271.5 s."""
    if len(kept) <= limit:
        return sorted(kept, key=lambda e: e.start)
    chosen = sorted(kept, key=lambda e: (bool(e.with_inputs), -(e.stop - e.start)))[:limit]
    return sorted(chosen, key=lambda e: e.start)


def fit_windows(episodes: Sequence[Episode]) -> list[TimeSlice]:
    """The windows a pair's fit reads: its episodes' stretches in time order, those that
    overlap (an episode's steady time is the settle time of the one before) joined into
    one, so that no row is fitted twice (a row in two segments would count its noise
    twice, and the intervals be narrower than the data allow)."""
    out: list[TimeSlice] = []
    for e in sorted(episodes, key=lambda e: e.start):
        start, stop = e.start.to_pydatetime(), e.stop.to_pydatetime()
        if out and start <= out[-1].end:
            out[-1] = TimeSlice(out[-1].start, max(out[-1].end, stop))
        else:
            out.append(TimeSlice(start, stop))
    return out


#: The fits a discovery made: ``{(windows, PV, inputs): (models.json, its directory)}``.
_Fits = dict[tuple[tuple[TimeSlice, ...], str, frozenset[str]], tuple[dict[str, Any], str]]


async def _fit_pair(
    history: History, pair: PairSpec, kept: Sequence[Episode], out: Path, done: _Fits
) -> tuple[dict[str, Any] | None, str]:
    """The pair fitted over its episodes (with the inputs that moved in them beside it):
    its model from ``models.json``, and the directory the fit wrote. A fit another pair
    made already, over the same windows and inputs (a DV and the OP that answers it, each
    over the other's episodes too), is that pair's: the same fit, not made twice."""
    where = out / f"{pair.pv}-{pair.mv}".replace("/", "_")
    windows = tuple(fit_windows(kept))
    # The inputs that moved beside it (a closed-loop episode's SP is its cause, no input
    # of the model: PV against OP); a pinning episode's own OP among them.
    beside = sorted({i for e in kept for i in (*e.with_inputs, e.mv)} - {pair.mv, pair.feedback_of})
    key = (windows, pair.pv, frozenset([pair.mv, *beside]))
    try:
        if key in done:
            doc, name = done[key]
        else:
            doc, name = await _fit(history, windows, where, pair, beside), where.name
            done[key] = doc, name
    except DataFileError as exc:
        return None, f"{where.name}: not fitted: {exc}"
    model = next((m for m in doc["models"] if m["pv"] == pair.pv and m["mv"] == pair.mv), None)
    if model is None:  # the fit was of the others (a DV alone, the pair's input still in it)
        why = {n["pv"]: n["reason"] for n in doc["run"]["not_fitted"]}.get(
            pair.pv, f"{pair.mv} did not move within a good stretch of its episodes"
        )
        return None, f"{name}: no model of {pair.pv} against {pair.mv}: {why}"
    return model, name


async def _fit(
    history: History,
    windows: Sequence[TimeSlice],
    where: Path,
    pair: PairSpec,
    beside: Sequence[str],
) -> dict[str, Any]:
    try:
        return await history.fit(windows, where, pvs=[pair.pv], mvs=[pair.mv, *beside])
    except DataFileError as exc:
        if exc.field != "--mv" or not beside:
            raise
        # An input seen to move beside it that the fit judges still over the episodes
        # (its own test of a DV's moves): the pair alone.
        return await history.fit(windows, where, pvs=[pair.pv], mvs=[pair.mv])


def _write(out: Path, doc: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / DISCOVER_FILE).write_text(json.dumps(doc, indent=2, default=str), encoding="utf-8")


def _episode(e: Episode) -> dict[str, Any]:
    return {
        "start": e.start.isoformat(),
        "stop": e.stop.isoformat(),
        "kind": e.kind,
        "moves": [_move(m) for m in e.moves],
        "with_inputs": list(e.with_inputs),
        "caused_by": list(e.caused_by),
    }


def _move(m: Move) -> dict[str, Any]:
    """A move: when, its size, and its size in noise SDs (``None`` for an input with no
    noise, an OP)."""
    sds = m.size_sd if math.isfinite(m.size_sd) else None
    return {"time": m.time.isoformat(), "size": m.size, "size_sd": sds}


def _refusal(r: Refusal) -> dict[str, Any]:
    return {"start": r.start.isoformat(), "stop": r.stop.isoformat(), "code": r.code, "why": r.why}
