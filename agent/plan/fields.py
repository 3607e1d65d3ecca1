"""The strict base and the number types every part of a plan is built from: a field
the plan does not know is refused, a plan once read cannot change, and no number is
NaN or infinite."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["Finite", "ModeName", "NonNegative", "Positive", "Strict"]

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
ModeName = Literal["MAN", "AUTO", "CAS"]


class Strict(BaseModel):
    """A plan's part: unknown fields refused, frozen once read."""

    model_config = ConfigDict(extra="forbid", frozen=True)
