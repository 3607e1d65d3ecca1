"""Models approved for use: an engineer marks a catalog model approved (who, when), and it
becomes its pair's **current** model — the one exports and the model matrix use —
superseding the pair's previous current one; an approval can be withdrawn.

A *pair* is a PV, an input (MV or DV), an instance and the conditions the model holds
for: a model fitted with AIC-103 in AUTO and one with it in MAN are two pairs, each with
its own current model. The database keeps one current model per pair itself (the
unique ``current_pair`` digest), so two engineers approving at once cannot leave two.

Withdrawing the current model leaves its pair without one (the previous model is not
brought back: an engineer approves the one to use).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Literal

from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.service.schema import ModelRow, iso

__all__ = [
    "Chosen",
    "UseChange",
    "approve_model",
    "approved_models",
    "pair_digest",
    "pair_text",
    "use_fields",
    "withdraw_model",
]

Which = Literal["current", "newest"]


def pair_digest(row: ModelRow) -> str:
    """The pair of a model as a digest: PV, input, instance and conditions (64 hex)."""
    key = [row.instance, row.pv, row.mv, row.conditions or {}]
    text = json.dumps(key, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def pair_text(row: ModelRow) -> str:
    """The pair of a model in words: ``TIC-101.PV/TIC-101.OP on unit-a (TIC-101 MAN, ...)``."""
    held = row.conditions or {}
    shown = ", ".join(f"{k} {v}" for k, v in sorted(held.items())) or "no conditions"
    return f"{row.pv}/{row.mv} on {row.instance} ({shown})"


def _held(row: ModelRow) -> str:
    """A model's conditions as ``LOOP=MODE, ...`` (``none``)."""
    return ", ".join(f"{k}={v}" for k, v in sorted((row.conditions or {}).items())) or "none"


def _approved(row: ModelRow) -> bool:
    return row.approved_at is not None and row.withdrawn_at is None


def use_fields(row: ModelRow) -> dict[str, Any]:
    """A model's approval in its JSON: ``approved`` (and not withdrawn), ``current``,
    who approved it and when, who withdrew it and when (``None`` where not)."""
    return {
        "approved": _approved(row),
        "current": row.current_pair is not None,
        "approved_by": row.approved_by,
        "approved_at": iso(row.approved_at),
        "withdrawn_by": row.withdrawn_by,
        "withdrawn_at": iso(row.withdrawn_at),
    }


@dataclass(frozen=True)
class UseChange:
    """What an approval or a withdrawal did, or why it was refused.

    Attributes
    ----------
    model_id
        The model.
    pair
        Its pair in words (:func:`pair_text`).
    superseded
        The pair's previous current model, which the approval superseded (``None``: none).
    refused
        Why nothing was changed (an answer 409), ``None`` when it was done.
    """

    model_id: int
    pair: str
    superseded: int | None = None
    refused: str | None = None

    @property
    def detail(self) -> str:
        """The audit row's detail."""
        if self.refused is not None:
            return f"model {self.model_id} ({self.pair}): {self.refused}"
        after = f"; supersedes model {self.superseded}" if self.superseded is not None else ""
        return f"model {self.model_id} ({self.pair}){after}"


def approve_model(session: Session, model_id: int, by: str, now: datetime) -> UseChange | None:
    """Approve a model for use: its pair's current model from now (``None``: no such model).

    Parameters
    ----------
    session
        A session whose commit makes the change (the database refuses a second current
        model of a pair committed at the same time: ``IntegrityError``).
    model_id
        The model.
    by
        The engineer's name.
    now
        When (UTC).
    """
    row = session.get(ModelRow, model_id)
    if row is None:
        return None
    pair = pair_text(row)
    if row.current_pair is not None:
        return UseChange(
            model_id, pair, refused=f"already the current model, approved by {row.approved_by}"
        )
    digest = pair_digest(row)
    previous = session.scalars(select(ModelRow).where(ModelRow.current_pair == digest)).first()
    if previous is not None:
        previous.current_pair = None
        session.flush()  # the old current one let go before the new one takes the digest
    row.approved_by, row.approved_at = by, now
    row.withdrawn_by = row.withdrawn_at = None
    row.current_pair = digest
    return UseChange(model_id, pair, superseded=None if previous is None else previous.id)


def withdraw_model(session: Session, model_id: int, by: str, now: datetime) -> UseChange | None:
    """Withdraw a model's approval: no longer used, nor its pair's current model (its
    pair then has none until another is approved); ``None``: no such model."""
    row = session.get(ModelRow, model_id)
    if row is None:
        return None
    pair = pair_text(row)
    if not _approved(row):
        return UseChange(model_id, pair, refused="not approved for use: nothing to withdraw")
    row.withdrawn_by, row.withdrawn_at = by, now
    row.current_pair = None
    return UseChange(model_id, pair)


@dataclass(frozen=True)
class Chosen:
    """The models of an instance approved for use, one per CV/input pair.

    Attributes
    ----------
    rows
        The chosen models, one per (PV, input).
    left_out
        Pairs of the instance's catalog without an approved model, in words (each
        ``PV/input: why``).
    """

    rows: tuple[ModelRow, ...]
    left_out: tuple[str, ...]


def approved_models(
    session: Session,
    instance: str,
    which: Which = "current",
    conditions: Mapping[str, str] | None = None,
) -> Chosen:
    """Per (PV, input) of ``instance`` the model to use: its current approved model
    (``which="current"``) or its newest approved one, current or superseded
    (``"newest"``); models whose conditions do not include ``conditions`` not looked at.

    A (PV, input) with approved models under two sets of conditions is ambiguous: it is
    left out, saying which conditions to choose between (give ``conditions``).
    """
    query = select(ModelRow).where(ModelRow.instance == instance).order_by(ModelRow.id)
    by_pair: dict[tuple[str, str], list[ModelRow]] = {}
    for row in session.scalars(query):
        held = row.conditions or {}
        if any(held.get(k) != v for k, v in (conditions or {}).items()):
            continue
        by_pair.setdefault((row.pv, row.mv), []).append(row)
    rows: list[ModelRow] = []
    left_out: list[str] = []
    for (pv, mv), models in by_pair.items():
        usable = [
            r
            for r in models
            if (r.current_pair is not None if which == "current" else _approved(r))
        ]
        newest_of: dict[str, ModelRow] = {}
        for r in usable:  # oldest first: the newest of each conditions last
            newest_of[pair_digest(r)] = r
        if not newest_of:
            ids = ", ".join(str(r.id) for r in models)
            what = "current approved" if which == "current" else "approved"
            left_out.append(f"{pv}/{mv}: no {what} model (models {ids})")
        elif len(newest_of) > 1:
            shown = "; ".join(f"model {r.id}: {_held(r)}" for r in newest_of.values())
            left_out.append(
                f"{pv}/{mv}: approved under different conditions ({shown}): choose with a condition"
            )
        else:
            rows.extend(newest_of.values())
    return Chosen(tuple(rows), tuple(left_out))
