"""Episodes of routine operation that can identify a model: where an input moved, and why
each stretch was kept or refused.

An **episode** of a pair (a PV against one of its inputs: an OP in MAN, an SP in AUTO, a
DV) is a stretch of history around one or more moves of the input by more than
``move_sd`` noise standard deviations, in which the loops the model depends on were in
their modes, no value was bad or frozen, the PV was steady before the first move, and no
other input of the PV moved with it (at the same time, which no fit can separate; at
other times it is fitted beside it, and the episode says so). It runs from ``steady_s``
before its first move to ``settle_s`` after its last: moves of the input within the
settle time of each other are one episode.

A stretch that looks like one and is not is **refused**, with a code and a sentence:

============== ==========================================================================
``mode``       a loop the model depends on was not in its mode (which, from when)
``bad``        a value was bad (NaN) in the episode
``frozen``     the PV did not change at all over the episode (a stuck transmitter)
``not-steady`` the PV was moving before the first move (by how much, against its noise)
``inseparable`` another input moved at the same time (which, when)
``feedback``   an OP moved only by its controller: no step of its SP (nor, against its
               loop's own PV, of a DV) explains it
``cut-short``  the record ends (or a break comes) before the PV has settled
============== ==========================================================================

The search is on arrays (one frame of history on the scan grid); :func:`find_in_chunks`
runs it over a window read a chunk at a time, with the overlap an episode needs, so that
memory stays that of a chunk whatever the window's length.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
import pandas as pd
from numpy.lib.stride_tricks import sliding_window_view
from scipy.ndimage import maximum_filter1d, minimum_filter1d

__all__ = [
    "Episode",
    "EpisodeOptions",
    "Episodes",
    "Move",
    "PairSpec",
    "Refusal",
    "Unexcited",
    "find_episodes",
    "find_in_chunks",
    "moves_of",
    "noise_sd",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Code = Literal["mode", "bad", "frozen", "not-steady", "inseparable", "feedback", "cut-short"]


@dataclass(frozen=True)
class EpisodeOptions:
    """How moves and episodes are told apart.

    Attributes
    ----------
    move_sd
        A move is a change of the input's level by more than this many noise SDs.
    level_scans
        Scans each side of a row whose medians give the level change there (ten: the
        change of a still, noisy input's level then has an SD of about half its noise,
        so a move of five noise SDs is nine of them, and a month of 1 s scans shows no
        false one).
    steady_sd
        The PV's drift over the steady time before the first move, in noise SDs, beyond
        which it was not steady.
    together_s
        Moves of two inputs closer than this are at the same time, s (default: two scans).
    """

    move_sd: float = 5.0
    level_scans: int = 10
    steady_sd: float = 3.0
    together_s: float | None = None


@dataclass(frozen=True)
class PairSpec:
    """A pair to look for, as the plan has it.

    Attributes
    ----------
    pv, mv
        The frame's columns of the PV and of the input.
    others
        Columns of the PV's other inputs (the plan's other MVs and DVs).
    settle_s
        Time the PV takes to settle after a move of the input (its prior's deadtime and
        four lags), s.
    feedback_of
        For an OP whose loop is in AUTO: the loop's SP column. Its moves are then the
        controller's, and an episode needs an external cause within it (see
        :meth:`causes`).
    feedback_pv
        The PV that controller answers (its loop's PV column).
    """

    pv: str
    mv: str
    others: tuple[str, ...]
    settle_s: float
    feedback_of: str | None = None
    feedback_pv: str | None = None

    def causes(self) -> tuple[str, ...]:
        """What moves an OP under feedback from outside its loop, so that an episode of
        it can identify the pair: a step of its SP; and, when ``pv`` is the PV its
        controller answers, a step of one of ``others`` (the controller answers its
        effect on ``pv``, fitted beside it). Of another PV (the air damper's OP of the
        O2 loop against the heater's temperature), the others' steps move the OP only
        through that loop's own PV, by what they do to it beside ``pv``: only its SP
        moves it apart from them. Empty for an input not under feedback."""
        if self.feedback_of is None:
            return ()
        if self.feedback_pv is not None and self.pv != self.feedback_pv:
            return (self.feedback_of,)
        return (self.feedback_of, *self.others)


@dataclass(frozen=True)
class Move:
    """One move of an input: when, and by how much (its units, and in noise SDs)."""

    time: pd.Timestamp
    size: float
    size_sd: float


@dataclass(frozen=True)
class Episode:
    """A stretch of history kept for the fit of ``pv`` against ``mv``.

    Attributes
    ----------
    start, stop
        The stretch's first and last rows' times.
    moves
        The input's moves in it.
    kind
        ``open-loop`` (the input moved by an operator or a disturbance) or
        ``closed-loop`` (an OP moved by its controller after an external cause).
    with_inputs
        The PV's other inputs that moved in it (at other times than its moves: fitted
        beside it).
    caused_by
        Of a closed-loop episode, the external causes that moved in it (its SP, a DV
        of its own PV); the SP is no input of the model (PV against OP), a DV is one
        of ``with_inputs``.
    """

    pv: str
    mv: str
    start: pd.Timestamp
    stop: pd.Timestamp
    moves: tuple[Move, ...]
    kind: Literal["open-loop", "closed-loop"]
    with_inputs: tuple[str, ...] = ()
    caused_by: tuple[str, ...] = ()


@dataclass(frozen=True)
class Refusal:
    """A stretch around moves of ``mv`` not kept, with its code and a sentence (and the
    time of the first of those moves)."""

    pv: str
    mv: str
    start: pd.Timestamp
    stop: pd.Timestamp
    code: Code
    why: str
    first_move: pd.Timestamp


@dataclass(frozen=True)
class Unexcited:
    """A pair with nothing to identify it from in the whole window, and why."""

    pv: str
    mv: str
    why: str


@dataclass(frozen=True)
class Episodes:
    """What a search found: the episodes kept and the stretches refused, in time order;
    the pairs with no stretch at all; every input's moves (of one frame's search)."""

    kept: tuple[Episode, ...] = ()
    refused: tuple[Refusal, ...] = ()
    unexcited: tuple[Unexcited, ...] = ()
    moves: Mapping[str, tuple[Move, ...]] = field(default_factory=dict)


def _unexcited(
    pairs: Sequence[PairSpec], found: Sequence[Episode | Refusal], options: EpisodeOptions
) -> tuple[Unexcited, ...]:
    seen = {(f.pv, f.mv) for f in found}
    out = []
    for p in pairs:
        if (p.pv, p.mv) in seen:
            continue
        if p.feedback_of is None:
            why = f"{p.mv} never moved by more than {options.move_sd:g} noise SDs in the window"
        else:
            why = (
                f"{p.mv} moved only by its controller (its moves are its PV's noise fed "
                f"back): no step of {' or '.join(p.causes())} in the window to identify "
                "it from"
            )
        out.append(Unexcited(p.pv, p.mv, why))
    return tuple(out)


def noise_sd(x: FloatArray) -> float:
    """A record's noise SD from its first differences, robust to its moves (their median
    absolute deviation, as a Gaussian's SD: 1.4826·MAD/√2), its units."""
    d = np.diff(x[np.isfinite(x)])
    if d.size < 2:
        return 0.0
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


def _level_change(x: FloatArray, w: int, threshold: float) -> FloatArray:
    """The change of ``x``'s level at each row, the median of the ``w`` rows from it on
    against that of the ``w`` rows before, where it can exceed ``threshold``; NaN
    elsewhere (and where fewer rows, or a NaN among them).

    The medians are taken only at the rows whose windows' extremes allow such a change
    (the after window's maximum against the before window's minimum, and the reverse): a
    still, noisy input has a few in a hundred, and a median costs several times a
    maximum."""
    change = np.full(x.size, np.nan)
    if x.size < 2 * w:
        return change
    windows = sliding_window_view(x, w)  # row i: x[i : i + w]
    # Each window's extremes by a running filter (half the cost of reducing the strided
    # windows; a window with a NaN may then pass, and its medians are NaN: not a move).
    high = maximum_filter1d(x, w, origin=-(w // 2))[: windows.shape[0]]
    low = minimum_filter1d(x, w, origin=-(w // 2))[: windows.shape[0]]
    k = np.arange(w, x.size - w + 1)  # rows with w rows before and w from them on
    may = (high[k] - low[k - w] > threshold) | (high[k - w] - low[k] > threshold)
    rows = k[may]
    if rows.size:
        after = np.median(windows[rows], axis=1)
        change[rows] = after - np.median(windows[rows - w], axis=1)
    return change


def moves_of(x: FloatArray, times: pd.DatetimeIndex, options: EpisodeOptions) -> tuple[Move, ...]:
    """The moves of one input: each run of rows where its level (the median of
    ``level_scans`` rows after against that of as many before) changed by more than
    ``move_sd`` noise SDs, sized by the largest such change and placed at the row where
    the input itself changed most (the first row of its new value, for a step).

    A noise-free input (an OP an operator moves) moves wherever it changes at all
    (beyond 1e-9 of its size)."""
    w = options.level_scans
    sd = noise_sd(x)
    floor = 1e-9 * max(float(np.nanmax(np.abs(x))) if np.isfinite(x).any() else 1.0, 1.0)
    threshold = max(options.move_sd * sd, floor)
    change = _level_change(x, w, threshold)
    big = np.abs(np.nan_to_num(change)) > threshold
    out: list[Move] = []
    # Each run of big rows, found on arrays (not a Python step per row).
    edges = np.diff(np.r_[0, big.astype(np.int8), 0])
    runs = zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True)
    for first, final in runs:
        k, end = int(first), int(final)
        # The level's medians see a step a row early (two of three rows after it are
        # new): the move is placed at the row whose own change is the largest, the first
        # row holding the new value.
        steps = np.abs(np.diff(x[max(k - 1, 0) : end + 2]))
        at = max(k - 1, 0) + 1 + int(np.argmax(np.nan_to_num(steps)))
        at = min(at, end)
        size = float(change[int(np.argmax(np.abs(np.nan_to_num(change[k : end + 1])))) + k])
        out.append(Move(times[at], size, abs(size) / sd if sd > 0 else float("inf")))
    return tuple(out)


def find_episodes(
    frame: pd.DataFrame,
    pairs: Sequence[PairSpec],
    scan_s: float,
    wrong_mode: Mapping[str, BoolArray] | None = None,
    options: EpisodeOptions | None = None,
) -> Episodes:
    """The episodes of each pair in one frame of history on the scan grid.

    Parameters
    ----------
    frame
        ``time`` and the pairs' columns (engineering units, NaN where not good).
    pairs
        The pairs to look for.
    scan_s
        The grid's interval, s.
    wrong_mode
        ``{"TAG not in MODE": rows}``: the rows where a loop the models depend on was not
        in its mode (see :func:`agent.history.window.read_history`'s mode rows).
    options
        How moves and episodes are told apart.

    Returns
    -------
    Episodes
        Kept and refused, in time order, with every input's moves.
    """
    opts = options or EpisodeOptions()
    times = pd.DatetimeIndex(frame["time"])
    inputs = {c for p in pairs for c in (p.mv, *p.others, *filter(None, [p.feedback_of]))}
    moves = {c: moves_of(frame[c].to_numpy(dtype=float), times, opts) for c in sorted(inputs)}
    kept: list[Episode] = []
    refused: list[Refusal] = []
    for pair in pairs:
        for stretch in _stretches(pair, moves, times, scan_s):
            verdict = _judge(pair, stretch, frame, moves, scan_s, wrong_mode or {}, opts)
            if isinstance(verdict, Episode):
                kept.append(verdict)
            else:
                refused.append(verdict)
    kept.sort(key=lambda e: (e.start, e.pv, e.mv))
    refused.sort(key=lambda r: (r.start, r.pv, r.mv))
    return Episodes(tuple(kept), tuple(refused), _unexcited(pairs, [*kept, *refused], opts), moves)


@dataclass(frozen=True)
class _Stretch:
    first: int  # row of the steady time's start
    last: int  # row of the settle time's end (inclusive), clipped to the frame
    moves: tuple[Move, ...]
    cut: bool  # the frame ended before the settle time did
    first_move: int  # row of its first move


def _row(times: pd.DatetimeIndex, t: pd.Timestamp) -> int:
    return int(times.searchsorted(t))


def _stretches(
    pair: PairSpec,
    moves: Mapping[str, tuple[Move, ...]],
    times: pd.DatetimeIndex,
    scan_s: float,
) -> list[_Stretch]:
    """The input's moves grouped (each within the settle time of the one before), each
    group with its steady time before and its settle time after."""
    own = moves[pair.mv] if pair.feedback_of is None else _causes(pair, moves)
    settle = round(pair.settle_s / scan_s)
    groups: list[list[Move]] = []
    for m in own:
        if groups and _row(times, m.time) - _row(times, groups[-1][-1].time) <= settle:
            groups[-1].append(m)
        else:
            groups.append([m])
    out = []
    for g in groups:
        first_row, last_row = _row(times, g[0].time), _row(times, g[-1].time)
        end = last_row + settle
        out.append(
            _Stretch(
                max(first_row - settle, 0),
                min(end, len(times) - 1),
                tuple(g),
                end >= len(times),
                first_row,
            )
        )
    return out


def _causes(pair: PairSpec, moves: Mapping[str, tuple[Move, ...]]) -> tuple[Move, ...]:
    """A controller's OP's moves and their possible external causes (its SP's steps and
    the PV's DVs'), in time order: one stretch holds a cause and the OP's answer."""
    assert pair.feedback_of is not None
    found = [*moves[pair.mv], *(m for c in pair.causes() for m in moves.get(c, ()))]
    return tuple(sorted(found, key=lambda m: m.time))


def _judge(
    pair: PairSpec,
    s: _Stretch,
    frame: pd.DataFrame,
    moves: Mapping[str, tuple[Move, ...]],
    scan_s: float,
    wrong_mode: Mapping[str, BoolArray],
    opts: EpisodeOptions,
) -> Episode | Refusal:
    times = frame["time"]
    start, stop = pd.Timestamp(times.iloc[s.first]), pd.Timestamp(times.iloc[s.last])

    def refuse(code: Code, why: str) -> Refusal:
        return Refusal(pair.pv, pair.mv, start, stop, code, why, s.moves[0].time)

    rows = slice(s.first, s.last + 1)
    for what, wrong in wrong_mode.items():
        hit = np.flatnonzero(wrong[rows])
        if hit.size:
            return refuse("mode", f"{what} from {times.iloc[s.first + hit[0]]}")
    columns = [pair.pv, pair.mv, *pair.others]
    for c in columns:
        bad = np.flatnonzero(~np.isfinite(frame[c].to_numpy(dtype=float)[rows]))
        if bad.size:
            return refuse("bad", f"{c} was bad at {times.iloc[s.first + bad[0]]}")
    if s.cut:
        return refuse(
            "cut-short",
            f"the record ends {stop} before {pair.pv} has settled "
            f"({pair.settle_s:g} s after the move at {s.moves[-1].time})",
        )
    pv = frame[pair.pv].to_numpy(dtype=float)
    if np.ptp(pv[rows]) == 0.0:
        return refuse("frozen", f"{pair.pv} did not change at all from {start} to {stop}")
    sd = noise_sd(pv[rows])
    first_move = s.first_move
    before = pv[s.first : first_move]
    if before.size >= 3 and sd > 0:
        slope = np.polyfit(np.arange(before.size), before, 1)[0]
        drift_sd = abs(slope) * before.size / sd
        if drift_sd > opts.steady_sd:
            return refuse(
                "not-steady",
                f"{pair.pv} drifted {drift_sd:.1f} noise SDs in the "
                f"{before.size * scan_s:g} s before the move at {s.moves[0].time}",
            )
    together = opts.together_s if opts.together_s is not None else 2.0 * scan_s
    others_moved: list[str] = []
    causes = set(pair.causes())
    for other in pair.others:
        theirs = [m for m in moves.get(other, ()) if start <= m.time <= stop]
        if not theirs:
            continue
        for m in s.moves if other not in causes else ():  # a cause's answer comes with it
            clash = [o for o in theirs if abs((o.time - m.time).total_seconds()) <= together]
            if clash:
                return refuse(
                    "inseparable",
                    f"{other} moved at {clash[0].time}, with "
                    f"{pair.mv}'s move at {m.time}: no fit can tell them apart",
                )
        others_moved.append(other)
    if pair.feedback_of is not None:
        return _closed_loop(pair, s, (start, stop), moves, tuple(others_moved), refuse)
    return Episode(pair.pv, pair.mv, start, stop, s.moves, "open-loop", tuple(others_moved))


def _closed_loop(
    pair: PairSpec,
    s: _Stretch,
    span: tuple[pd.Timestamp, pd.Timestamp],
    moves: Mapping[str, tuple[Move, ...]],
    beside: tuple[str, ...],
    refuse: Callable[[Code, str], Refusal],
) -> Episode | Refusal:
    """A stretch of an OP under feedback: a closed-loop episode when one of its causes
    (:meth:`PairSpec.causes`) moved in it, refused as ``feedback`` otherwise."""
    start, stop = span
    causes = pair.causes()
    caused = [c for c in causes if any(start <= m.time <= stop for m in moves.get(c, ()))]
    if not caused:
        answers = (
            f" (it answers {pair.feedback_pv}, not {pair.pv})"
            if pair.feedback_pv is not None and pair.feedback_pv != pair.pv
            else ""
        )
        return refuse(
            "feedback",
            f"{pair.mv} moved by its controller only from {start} to {stop}{answers}: "
            f"no step of {' or '.join(sorted(causes))} to identify it from",
        )
    own = tuple(m for m in moves[pair.mv] if start <= m.time <= stop)
    return Episode(
        pair.pv, pair.mv, start, stop, own or s.moves, "closed-loop", beside, tuple(caused)
    )


def _first_move(found: Episode | Refusal) -> pd.Timestamp:
    return found.moves[0].time if isinstance(found, Episode) else found.first_move


class EpisodeSearch:
    """:func:`find_episodes` over a window fed a chunk at a time (:meth:`feed`), for a
    reader that cannot hold the window (:func:`find_in_chunks` for one that iterates).

    Each chunk is searched after the tail of the one before: the rows from the steady
    time of the first move not yet decided on. A stretch is decided in the first chunk
    that holds it whole (its last move's settle time and the rows its moves' levels
    need), so memory is that of a chunk and of the stretches still open, whatever the
    window's length, and an episode across a chunk's edge is found once, whole.

    Parameters
    ----------
    pairs, scan_s, options
        As :func:`find_episodes`.
    modes
        The ``wrong_mode`` rows of a frame (each frame searched is a chunk after a tail).
    """

    def __init__(
        self,
        pairs: Sequence[PairSpec],
        scan_s: float,
        modes: Callable[[pd.DataFrame], Mapping[str, BoolArray]] | None = None,
        options: EpisodeOptions | None = None,
    ) -> None:
        self.pairs, self.scan_s, self.modes = pairs, scan_s, modes
        self.options = options or EpisodeOptions()
        settle = round(max(p.settle_s for p in pairs) / scan_s)
        self._before = settle + 2 * self.options.level_scans + 1
        self._decided: list[Episode | Refusal] = []
        self._until: pd.Timestamp | None = None
        self._tail: pd.DataFrame | None = None

    def feed(self, chunk: pd.DataFrame, *, last: bool = False) -> None:
        """Search the next chunk (``last``: the window ends with it)."""
        frame = chunk if self._tail is None else pd.concat([self._tail, chunk], ignore_index=True)
        found = find_episodes(
            frame, self.pairs, self.scan_s, self.modes(frame) if self.modes else None, self.options
        )
        times = pd.DatetimeIndex(frame["time"])
        edge = times[max(len(frame) - self.options.level_scans - 1, 0)]
        open_: list[pd.Timestamp] = []
        every: list[Episode | Refusal] = [*found.kept, *found.refused]
        for f in every:
            first = _first_move(f)
            if self._until is not None and first < self._until:
                continue  # decided in a chunk before
            cut = isinstance(f, Refusal) and f.code == "cut-short"
            if not last and (first >= edge or cut):
                open_.append(first)
            else:
                self._decided.append(f)
        self._until = min([*open_, edge])
        start = max(_row(times, self._until) - self._before, 0)
        self._tail = frame.iloc[start:].reset_index(drop=True)

    def result(self) -> Episodes:
        """What was found, once the last chunk was fed."""
        kept = sorted(
            (f for f in self._decided if isinstance(f, Episode)),
            key=lambda e: (e.start, e.pv, e.mv),
        )
        refused = sorted(
            (f for f in self._decided if isinstance(f, Refusal)),
            key=lambda r: (r.start, r.pv, r.mv),
        )
        return Episodes(
            tuple(kept), tuple(refused), _unexcited(self.pairs, self._decided, self.options)
        )


def find_in_chunks(
    chunks: Iterable[pd.DataFrame],
    pairs: Sequence[PairSpec],
    scan_s: float,
    modes: Callable[[pd.DataFrame], Mapping[str, BoolArray]] | None = None,
    options: EpisodeOptions | None = None,
) -> Episodes:
    """:class:`EpisodeSearch` over consecutive frames on one scan grid (``time`` and the
    pairs' columns)."""
    search = EpisodeSearch(pairs, scan_s, modes, options)
    items = iter(chunks)
    chunk = next(items, None)
    while chunk is not None:
        following = next(items, None)
        search.feed(chunk, last=following is None)
        chunk = following
    return search.result()
