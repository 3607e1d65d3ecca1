"""What each model holds for: the kind of its test (``open-loop``: its MV's OP written in
MAN; ``closed-loop``: its loop's SP written in AUTO), the modes of the other loops the plan
depends on, and the tuning (KC, TI, TD) of those kept in AUTO or CAS as read at the start
of the test — with a ``tuning-changed`` warning naming each parameter that read otherwise
at its end, from what to what, and ``tuning-unchecked`` where the end was not read.

The MV's own loop is not among the conditions: its mode is the test's kind, which the
model states apart (``test``), so an open-loop and a closed-loop model of one process
are models of the same conditions.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from agent.identify import FitResult, FitWarning
from agent.plan import Plan
from agent.run.record.conditions import TUNING_PARAMS, RunConditions, TuningRead

__all__ = ["kind_of_test", "tuning_changes", "with_conditions"]


def kind_of_test(plan: Plan, mv: str) -> str | None:
    """``open-loop`` (the MV's OP written, its loop in MAN) or ``closed-loop`` (its SP
    written, the loop in AUTO) for a model against ``mv`` (``TAG.OP``); ``None`` for a
    DV, which the test does not move."""
    tag = mv.rsplit(".", 1)[0]
    for m in plan.mvs:
        if m.tag == tag:
            return "open-loop" if m.write == "OP" else "closed-loop"
    return None


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def tuning_changes(start: TuningRead, end: TuningRead) -> dict[str, list[tuple[str, float, float]]]:
    """``{loop: [(param, at the start, at the end), ...]}`` of each tuning parameter read
    as a number at both ends of the test and not the same."""
    out: dict[str, list[tuple[str, float, float]]] = {}
    for loop, params in start.loops.items():
        later = end.loops.get(loop, {})
        for p, was in params.items():
            now = later.get(p)
            if isinstance(was, float) and isinstance(now, float) and not _same(was, now):
                out.setdefault(loop, []).append((p, was, now))
    return out


def _numbers(read: TuningRead | None, loop: str) -> set[str]:
    """The parameters of ``loop`` that ``read`` has as numbers."""
    params = read.loops.get(loop, {}) if read is not None else {}
    return {p for p, v in params.items() if isinstance(v, float)}


def _changed(loop: str, changes: Sequence[tuple[str, float, float]]) -> FitWarning:
    said = ", ".join(f"{p} {a:g} -> {b:g}" for p, a, b in changes)
    figures = {f"{loop}.{p}.start": a for p, a, _ in changes}
    figures |= {f"{loop}.{p}.end": b for p, _, b in changes}
    return FitWarning(
        "tuning-changed",
        f"{loop}'s tuning changed during the test ({said}): the model holds for neither "
        "tuning alone — test again with it held",
        figures,
    )


def _warnings(loops: Sequence[str], held: RunConditions) -> list[FitWarning]:
    """A model's warnings on the tuning of ``loops`` (those it holds for): each loop's
    change, and the parameters read at the start but not checked at the end."""
    if held.start is None:
        return []
    changed = tuning_changes(held.start, held.end) if held.end is not None else {}
    out = [_changed(loop, changed[loop]) for loop in loops if loop in changed]
    unchecked = [
        f"{loop}.{p}"
        for loop in loops
        for p in TUNING_PARAMS
        if p in _numbers(held.start, loop) - _numbers(held.end, loop)
    ]
    if unchecked:
        out.append(
            FitWarning(
                "tuning-unchecked",
                f"the tuning of {', '.join(dict.fromkeys(u.rsplit('.', 1)[0] for u in unchecked))} "
                f"was read {held.read} ({', '.join(unchecked)} not read again at the end): "
                "the model holds for it only if nobody changed it over the record",
            )
        )
    return out


def _model_conditions(plan: Plan, model: dict[str, Any], held: RunConditions) -> list[FitWarning]:
    """Set ``test``, ``conditions`` (``{loop: mode}``) and ``tuning`` of one model
    document; its warnings on the tuning."""
    kind = kind_of_test(plan, str(model["mv"])) if model.get("input") != "dv" else None
    own = str(model["mv"]).rsplit(".", 1)[0] if kind is not None else None
    modes = {tag: str(mode) for tag, mode in plan.wanted_modes().items() if tag != own}
    model["test"] = kind
    model["conditions"] = modes
    start = held.start.loops if held.start is not None else {}
    model["tuning"] = {
        lp: dict(start[lp]) if lp in start else "not read"
        for lp, mode in modes.items()
        if mode in ("AUTO", "CAS")
    }
    return _warnings(list(model["tuning"]), held)


def with_conditions(
    doc: Mapping[str, Any],
    results: Sequence[FitResult],
    plan: Plan,
    held: RunConditions | None,
) -> tuple[dict[str, Any], tuple[FitResult, ...]]:
    """The ``models.json`` document (its models in the results' path order) and the fits,
    each model with what it holds for and its tuning warnings; the document's ``run``
    gets the reads (``tuning``).

    Parameters
    ----------
    doc
        The ``models.json`` document, each model's ``input`` (``mv``/``dv``) set.
    results
        The fits, whose paths are the document's models in order.
    plan
        The plan fitted.
    held
        The tuning read for the record (``None``: none read).
    """
    held = held or RunConditions(None, None, "not read")
    out = dict(doc)
    out["run"] = {**doc["run"], "tuning": held.to_dict()}
    models = [dict(m) for m in doc["models"]]
    out["models"] = models
    said = [_model_conditions(plan, m, held) for m in models]
    for m, extra in zip(models, said, strict=True):
        if extra:
            m["warnings"] = [*m.get("warnings", []), *(w.to_dict() for w in extra)]
    it = iter(said)
    fitted = tuple(
        replace(r, paths=tuple(replace(p, warnings=(*p.warnings, *next(it))) for p in r.paths))
        for r in results
    )
    return out, fitted
