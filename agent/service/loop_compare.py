"""A closed-loop model beside the open-loop model of the same pair: where its 95 %
intervals miss the open-loop model's values, the catalog says so (issue 27, item 11: two
grade-A models of one process, the open-loop deadtime 274.3 s outside the closed-loop
FOPDT's [257.5, 265.7] s, and nothing said).

The test's kind is the model's ``test`` (``open-loop`` or ``closed-loop``; ``open`` or
``closed`` too) where it says, else the mode of the MV's own loop in its conditions
(MAN: open loop; AUTO or CAS: closed loop). The gain and the deadtime are compared
whatever the structures; the lag only between models of one structure (a second order's
first lag is not an FOPDT's).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from agent.service.schema import ModelRow

__all__ = ["kind_of_test", "open_loop_checks"]

_OPEN, _CLOSED = "open-loop", "closed-loop"


def kind_of_test(row: ModelRow) -> str | None:
    """``open-loop``, ``closed-loop`` or ``None`` (unknown) of a model's test."""
    said = str((row.doc or {}).get("test") or "").lower()
    for kind in (_OPEN, _CLOSED):
        if said.startswith(kind.split("-")[0]):  # "open-loop", "open", "closed loop", ...
            return kind
    loop = row.mv.rsplit(".", 1)[0]
    mode = (row.conditions or {}).get(loop)
    if mode == "MAN":
        return _OPEN
    if mode in ("AUTO", "CAS"):
        return _CLOSED
    return None


def _interval(row: ModelRow, name: str) -> tuple[float, float] | None:
    ci = ((row.doc or {}).get("ci95") or {}).get(name)
    if not isinstance(ci, list | tuple) or len(ci) != 2:
        return None
    lo = -math.inf if ci[0] is None else float(ci[0])
    hi = math.inf if ci[1] is None else float(ci[1])
    return lo, hi


def _misses(closed: ModelRow, opened: ModelRow) -> list[str]:
    """The closed-loop model's intervals that miss the open-loop model's values, in words."""
    names = ["gain", "deadtime_s"] + (["lag_s"] if closed.type == opened.type else [])
    out = []
    for name in names:
        ci = _interval(closed, name)
        value = float(getattr(opened, name))
        if ci is None or not math.isfinite(value) or ci[0] <= value <= ci[1]:
            continue
        unit = "" if name == "gain" else " s"
        mine = float(getattr(closed, name))
        out.append(
            f"{name} {mine:.4g}{unit} [{ci[0]:.4g}, {ci[1]:.4g}] misses the open loop's "
            f"{value:.4g}{unit}"
        )
    return out


def open_loop_checks(rows: Iterable[ModelRow]) -> dict[int, Mapping[str, Any]]:
    """Per closed-loop model with an open-loop model of its pair (same PV, input and
    instance; the newest one), the comparison: ``{"model_id", "misses": [...]}``, the
    misses empty when every interval holds the open-loop value.

    Parameters
    ----------
    rows
        Models, any order.
    """
    rows = list(rows)
    opened: dict[tuple[str, str, str], ModelRow] = {}
    for row in sorted(rows, key=lambda r: r.id):
        if kind_of_test(row) == _OPEN:
            opened[(row.instance, row.pv, row.mv)] = row
    out: dict[int, Mapping[str, Any]] = {}
    for row in rows:
        other = opened.get((row.instance, row.pv, row.mv))
        if kind_of_test(row) == _CLOSED and other is not None:
            out[row.id] = {"model_id": other.id, "misses": _misses(row, other)}
    return out
