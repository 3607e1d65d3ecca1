"""Routine operation of a simulated plant: what operators and the plant do between tests.

A plant file's ``routine`` section makes the plant move by itself, as a plant does on an
ordinary day, so that its history holds what a historian holds (issue 28: models from
routine operation, and models kept true):

- ``moves``: an operator moves a loop's OP now and then while the loop is in MAN, and its
  SP while it is in AUTO (steps of a random size within ``op_step``/``sp_step``, towards
  the middle of a band around the loop's initial value once beyond half of it);
- ``manual``: a loop is put in MAN now and then for a spell (``hours``), then back to AUTO
  (its OP held meanwhile, unless ``moves`` moves it);
- ``feeds``: a disturbance (the feed rate) steps now and then, kept within its band;
- ``drift``: a path's gain changes slowly (``ratio`` reached over ``over_h`` hours from
  ``from_day``): the plant a model was fitted on is not the plant any more.

Events come at random times (a Poisson process of ``per_day`` on average), drawn from the
plant's seed: the same file gives the same day. Every event is logged
(:attr:`Routine.log`), so a test knows the truth it checks a discovery against.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Annotated, Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agent.errors import SimulationError
from agent.sim.outcome import WriteOutcome
from agent.sim.pid import Mode


class Plant(Protocol):
    """What routine operation needs of the plant (:class:`agent.sim.plant.Plant`)."""

    path_factor: list[float]

    @property
    def t_s(self) -> float: ...
    def value(self, name: str) -> float: ...
    def write(self, name: str, value: float) -> WriteOutcome: ...
    def set_mode_as_operator(self, tag: str, mode: Mode) -> WriteOutcome: ...
    def disturbance(self, name: str) -> float: ...
    def inject_disturbance(self, name: str, step: float) -> float: ...
    def path_index(self, signal: str, source: str) -> int: ...
    def loop_tags(self) -> list[str]: ...


__all__ = [
    "DriftDef",
    "FeedDef",
    "ManualDef",
    "MoveDef",
    "Plant",
    "Routine",
    "RoutineDef",
    "RoutineEvent",
]

DAY_S = 86_400.0
PerDay = Annotated[float, Field(gt=0.0, le=1440.0, allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
Step = tuple[Positive, Positive]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MoveDef(_Strict):
    """An operator's moves of one loop: the OP in MAN, the SP in AUTO (engineering units)."""

    loop: str
    per_day: PerDay
    op_step: Step | None = None
    op_band: Positive = 10.0
    sp_step: Step | None = None
    sp_band: Positive = 10.0


class ManualDef(_Strict):
    """A loop put in MAN now and then for a spell of ``hours`` (low, high), then AUTO."""

    loop: str
    per_day: PerDay
    hours: Step = (0.5, 1.5)


class FeedDef(_Strict):
    """A disturbance stepping now and then by ``step`` (low, high), within ``band``."""

    disturbance: str
    per_day: PerDay
    step: Step
    band: Positive


class DriftDef(_Strict):
    """A path's gain (signal ``signal``, from ``source``) changed by ``ratio`` over
    ``over_h`` hours from day ``from_day`` on."""

    signal: str
    source: str = Field(alias="from")
    ratio: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
    from_day: Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
    over_h: Positive = 1.0


class RoutineDef(_Strict):
    """A plant file's ``routine`` section (see the module's description)."""

    moves: list[MoveDef] = Field(default_factory=list)
    manual: list[ManualDef] = Field(default_factory=list)
    feeds: list[FeedDef] = Field(default_factory=list)
    drift: list[DriftDef] = Field(default_factory=list)


@dataclass(frozen=True)
class RoutineEvent:
    """What routine operation did.

    Attributes
    ----------
    t_s
        Plant time, s since the plant's start.
    kind
        ``op``, ``sp`` (an operator's move), ``mode`` (a loop to MAN or back to AUTO),
        ``feed`` (a disturbance's step) or ``drift`` (a path's gain factor now).
    tag
        The tag written (``TIC-101.OP``), the disturbance, or the drifting path
        (``signal<-source``).
    before, after
        Its value before and after, in its units (a mode as its integer; a drift's gain
        factor).
    """

    t_s: float
    kind: Literal["op", "sp", "mode", "feed", "drift"]
    tag: str
    before: float
    after: float


class Routine:
    """Routine operation, stepped by the plant after each of its steps (:meth:`due`).

    Parameters
    ----------
    spec
        The plant file's ``routine`` section.
    seed
        The plant's seed.
    plant
        The plant it acts on.

    Raises
    ------
    SimulationError
        When the section names a loop, disturbance or path the plant does not have.
    """

    def __init__(self, spec: RoutineDef, seed: int, plant: Plant) -> None:
        self.spec = spec
        self.log: list[RoutineEvent] = []
        self._rng = np.random.default_rng([seed, 28])
        self._queue: list[tuple[float, int, str, int]] = []  # (t_s, order, kind, index)
        self._order = 0
        self._back_to_auto: dict[str, float] = {}
        loops = set(plant.loop_tags())
        for loop in [m.loop for m in spec.moves] + [m.loop for m in spec.manual]:
            if loop not in loops:
                raise SimulationError(f"routine names loop {loop!r}; the plant has {sorted(loops)}")
        self._op0 = {m.loop: plant.value(f"{m.loop}.OP") for m in spec.moves}
        self._sp0 = {m.loop: plant.value(f"{m.loop}.SP") for m in spec.moves}
        self._base = {f.disturbance: plant.disturbance(f.disturbance) for f in spec.feeds}
        self._drifting = [(d, plant.path_index(d.signal, d.source)) for d in spec.drift]
        rates = (
            [("move", i, m.per_day) for i, m in enumerate(spec.moves)]
            + [("manual", i, m.per_day) for i, m in enumerate(spec.manual)]
            + [("feed", i, f.per_day) for i, f in enumerate(spec.feeds)]
        )
        for kind, i, per_day in rates:
            self._schedule(kind, i, 0.0, per_day)

    def _schedule(self, kind: str, index: int, after_s: float, per_day: float) -> None:
        gap = float(self._rng.exponential(DAY_S / per_day))
        self._order += 1
        heapq.heappush(self._queue, (after_s + gap, self._order, kind, index))

    @staticmethod
    def gain_factor(d: DriftDef, t_s: float) -> float:
        """A drifting path's gain factor at plant time ``t_s``, s (1 before it starts)."""
        done = (t_s - d.from_day * DAY_S) / (3600.0 * d.over_h)
        return 1.0 + (d.ratio - 1.0) * min(max(done, 0.0), 1.0)

    def due(self, plant: Plant) -> None:
        """Do what is due at the plant's time: the drifting gains, the spells in MAN that
        end, the moves and steps whose time has come."""
        t = plant.t_s
        for d, i in self._drifting:
            self._drift(plant, d, i, t)
        for loop, when in list(self._back_to_auto.items()):
            if t >= when:
                del self._back_to_auto[loop]
                self._mode(plant, loop, Mode.AUTO)
        while self._queue and self._queue[0][0] <= t:
            _, _, kind, i = heapq.heappop(self._queue)
            if kind == "move":
                self._move(plant, self.spec.moves[i])
                self._schedule(kind, i, t, self.spec.moves[i].per_day)
            elif kind == "manual":
                self._spell(plant, self.spec.manual[i])
                self._schedule(kind, i, t, self.spec.manual[i].per_day)
            else:
                self._feed(plant, self.spec.feeds[i])
                self._schedule(kind, i, t, self.spec.feeds[i].per_day)

    def _drift(self, plant: Plant, d: DriftDef, index: int, t: float) -> None:
        before = plant.path_factor[index]
        after = self.gain_factor(d, t)
        if after == before:
            return
        plant.path_factor[index] = after
        tag = f"{d.signal}<-{d.source}"
        last = next((e.t_s for e in reversed(self.log) if e.tag == tag), -math.inf)
        if t - last >= 3600.0 or after == d.ratio:  # logged hourly, and when done
            self.log.append(RoutineEvent(t, "drift", tag, before, after))

    def _step_toward(self, value: float, centre: float, band: float, size: Step) -> float:
        step = float(self._rng.uniform(*size))
        sign = float(self._rng.choice((-1.0, 1.0)))
        if abs(value - centre) > band / 2.0:
            sign = -1.0 if value > centre else 1.0
        return value + sign * step

    def _move(self, plant: Plant, m: MoveDef) -> None:
        mode = Mode(int(plant.value(f"{m.loop}.MODE")))
        if mode is Mode.MAN and m.op_step is not None:
            tag, centre, band, size = f"{m.loop}.OP", self._op0[m.loop], m.op_band, m.op_step
        elif mode is Mode.AUTO and m.sp_step is not None:
            tag, centre, band, size = f"{m.loop}.SP", self._sp0[m.loop], m.sp_band, m.sp_step
        else:
            return  # nothing this operator moves in the loop's mode now
        before = plant.value(tag)
        after = self._step_toward(before, centre, band, size)
        if plant.write(tag, after) is WriteOutcome.OK:
            kind: Literal["op", "sp"] = "op" if tag.endswith(".OP") else "sp"
            self.log.append(RoutineEvent(plant.t_s, kind, tag, before, after))

    def _spell(self, plant: Plant, m: ManualDef) -> None:
        in_auto = Mode(int(plant.value(f"{m.loop}.MODE"))) is Mode.AUTO
        if m.loop in self._back_to_auto or not in_auto:
            return
        if self._mode(plant, m.loop, Mode.MAN):
            self._back_to_auto[m.loop] = plant.t_s + 3600.0 * float(self._rng.uniform(*m.hours))

    def _mode(self, plant: Plant, loop: str, mode: Mode) -> bool:
        before = plant.value(f"{loop}.MODE")
        if plant.set_mode_as_operator(loop, mode) is not WriteOutcome.OK:
            return False
        self.log.append(RoutineEvent(plant.t_s, "mode", f"{loop}.MODE", before, float(mode)))
        return True

    def _feed(self, plant: Plant, f: FeedDef) -> None:
        before = plant.disturbance(f.disturbance)
        after = self._step_toward(before, self._base[f.disturbance], f.band, f.step)
        plant.inject_disturbance(f.disturbance, after - before)
        self.log.append(RoutineEvent(plant.t_s, "feed", f.disturbance, before, after))
