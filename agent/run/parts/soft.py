"""Soft CV limits: a designed move held or reversed when the MV's level would push a CV
beyond its soft limit (:mod:`agent.run.kernel.relief` decides), a reversal's minimum hold,
and each relief kept, logged and journalled."""

from __future__ import annotations

import math

from agent.errors import RecordError
from agent.logs import get_logger
from agent.run.kernel.monitor import Abort, AbortCause
from agent.run.kernel.relief import (
    Relief,
    SoftState,
    model_map,
    relieve,
    reversal,
    trusted_models,
)
from agent.run.parts.landing import Landing
from agent.run.parts.moves import Move
from agent.run.parts.shared import RunningTest, TestEnds
from agent.run.record.events import ReliefEvent

__all__ = ["SoftLimits"]

_log = get_logger(__name__)


class SoftLimits:
    """The soft limits of ``test``'s CVs, a reversal made by ``landing``."""

    def __init__(self, test: RunningTest, landing: Landing) -> None:
        self.test = test
        self.landing = landing

    async def reverse_where_pushing(self) -> None:
        now_s = self.test.elapsed_s()
        scan = self.test.plan.scan_s
        grid = round(now_s / scan) * scan  # the scan this wake is for
        for mv in self.test.plan.mvs:
            if self.relief_hold_left(mv.node) > 0.0 or mv.node not in self.test.live.in_force:
                continue
            history = self.test.live.histories.get(mv.node, [])
            if len(history) > 1 and grid - history[-1][0] < mv.min_hold_s - 1e-9:
                continue  # the designed move just made keeps its minimum hold too
            current = self.test.live.in_force[mv.node]
            base = self.test.initial.get(mv.node, current)
            relief = reversal(self.test.plan, mv, current, base, self._soft_state(grid))
            if relief is not None and relief.made is not None:
                self._note_relief(relief)
                self.test.live.relieved_at[mv.node] = grid
                await self.landing.make(Move(grid, mv.node, relief.made))

    def _soft_state(self, now_s: float) -> SoftState:
        """What soft limits judge on now: the CVs' latest values, the MVs' histories and
        the models (the latest refit's trusted ones over the priors)."""
        verdict = self.test.live.verdict
        models = model_map(self.test.plan, trusted_models(verdict.pairs if verdict else ()))
        return SoftState(self.test.live.cv_values, self.test.live.histories, models, now_s)

    def limited(self, move: Move) -> Move | None:
        """The move to make for a designed one, the CVs' soft limits considered: as
        designed, reversed, or ``None`` (held, or nothing to change after a hold)."""
        current = self.test.live.in_force.get(move.node, math.nan)
        if move.value == current:
            return None  # an earlier hold or reversal left the MV where this move goes
        mv = self.test.mv_plans[move.node]
        base = self.test.initial.get(move.node, current)
        now_s = self.test.elapsed_s()
        relief = relieve(self.test.plan, mv, move.value, current, base, self._soft_state(now_s))
        if relief is None:
            return move
        self._note_relief(relief)
        if relief.made is None:
            return None
        self.test.live.relieved_at[move.node] = move.t_s
        return Move(move.t_s, move.node, relief.made)

    def _note_relief(self, relief: Relief) -> None:
        """A move held or reversed: kept, logged and journalled (a journal that cannot
        take it ends the test, as a write's would)."""
        self.test.live.reliefs.append(relief)
        _log.warning("designed move changed for a soft CV limit", reason=relief.why)
        if self.test.journal is None:
            return
        event = ReliefEvent(
            relief.node,
            relief.asked,
            relief.made if relief.made is not None else math.nan,
            relief.cv,
            relief.side,
            relief.limit,
            relief.value,
            relief.predicted,
            relief.why,
            self.test.clock.now(),
        )
        try:
            self.test.journal.append(event)
        except RecordError as exc:
            raise TestEnds(Abort(AbortCause.RECORD_FAILED, str(exc))) from None

    def relief_hold_left(self, node: str) -> float:
        """How long the MV must still hold its value after the agent reversed it for a
        soft limit (its minimum hold, to the next scan), s; 0 when free to move."""
        relieved = self.test.live.relieved_at.get(node)
        if relieved is None:
            return 0.0
        mv = self.test.mv_plans[node]
        scan = self.test.plan.scan_s
        free = math.ceil((relieved + mv.min_hold_s) / scan - 1e-9) * scan
        now_s = self.test.elapsed_s()
        return max(free - now_s, 0.0)
