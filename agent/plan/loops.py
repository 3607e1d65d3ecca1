"""A loop that differs from the convention (:class:`LoopPlan`): the nodes it lacks, a
target mode node of its own, the secondary of a cascade."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from agent.plan.fields import Strict

__all__ = ["LoopPlan"]


class LoopPlan(Strict):
    """A loop that differs from the convention (PV, SP, OP and one MODE node).

    ``absent`` names the nodes it does not have (a hand controller: ``[PV, SP]``; a
    valve with no mode: ``[PV, SP, MODE]``). ``mode_target``: its target mode is a node
    of its own, logical tag ``TAG.MODE_TARGET``, and ``TAG.MODE`` is the actual mode
    (Foundation Fieldbus, DeltaV).
    """

    absent: list[Literal["PV", "SP", "MODE"]] = Field(default_factory=list)
    mode_target: bool = False
    cascade_to: str | None = Field(
        default=None,
        description="the secondary loop whose SP this loop's OP sets (its PV and SP are "
        "recorded, and the models say the OP's factor to that SP)",
    )

    @model_validator(mode="after")
    def _target_needs_mode(self) -> LoopPlan:
        if self.mode_target and "MODE" in self.absent:
            raise ValueError("a loop without a MODE node has no target mode node either")
        return self
