"""The model catalog as an export source: per CV/input pair of an instance, the model
approved for use (:mod:`agent.service.model_use`), as the ``models.json`` sources the
model matrix is built from (:func:`agent.export.matrix.build_matrix`); and a run's own
models from the catalog, for the matrix of one run.

Each model is a source of its own whose run is the model's (its id, its scan — the
fit's — and, as its end, when the model was fitted), so every rule of the matrix (one
interval, one horizon, zeroed curves) holds as for run directories.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from agent.export.matrix import Source
from agent.service.model_use import Which, approved_models
from agent.service.schema import ModelRow, iso

__all__ = ["CatalogSources", "catalog_sources", "model_source", "run_sources"]


def model_source(row: ModelRow) -> Source:
    """One catalog model as a ``models.json`` source of one model (its scan the fit's)."""
    doc = dict(row.doc)
    scan = (doc.get("fit") or {}).get("ts_s")
    run = {"id": row.run_id, "scan_s": scan, "end": iso(row.created_at)}
    return Source(f"catalog model {row.id} (run {row.run_id})", {"run": run, "models": [doc]})


@dataclass(frozen=True)
class CatalogSources:
    """The sources of an export from the catalog, and what was chosen and left out.

    Attributes
    ----------
    sources
        One per model chosen.
    model_ids
        Per (PV, input) the model chosen.
    chosen
        Per model chosen, a line saying which it is (id, run, who approved it, when,
        current or the newest approved).
    left_out
        Pairs without an approved model, each with why.
    """

    sources: tuple[Source, ...]
    model_ids: Mapping[tuple[str, str], int]
    chosen: tuple[str, ...]
    left_out: tuple[str, ...]


def catalog_sources(
    session: Session,
    instance: str,
    which: Which = "current",
    conditions: Mapping[str, str] | None = None,
) -> CatalogSources:
    """The approved models of ``instance`` as export sources.

    Parameters
    ----------
    session
        The catalog's database.
    instance
        The instance (unit, site) whose models.
    which
        ``current``: each pair's current approved model; ``newest``: its newest approved
        one, current or superseded.
    conditions
        Only models whose conditions include these ``{loop: mode}``.
    """
    chosen = approved_models(session, instance, which, conditions)
    lines = tuple(
        f"{r.pv}/{r.mv}: model {r.id} of run {r.run_id}, approved by {r.approved_by} at "
        f"{iso(r.approved_at)} ({'current' if r.current_pair else 'newest approved'})"
        for r in chosen.rows
    )
    return CatalogSources(
        tuple(model_source(r) for r in chosen.rows),
        {(r.pv, r.mv): r.id for r in chosen.rows},
        lines,
        chosen.left_out,
    )


def run_sources(
    session: Session, run_id: str
) -> tuple[tuple[Source, ...], dict[tuple[str, str], int]]:
    """A run's models in the catalog as export sources, and per (PV, input) the model's id
    (empty: no models, or no such run)."""
    rows = list(
        session.scalars(select(ModelRow).where(ModelRow.run_id == run_id).order_by(ModelRow.id))
    )
    return (
        tuple(model_source(r) for r in rows),
        {(r.pv, r.mv): r.id for r in rows},
    )
