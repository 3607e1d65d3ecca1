"""``/api/v1/matrix``: the model matrix the page draws — of one run's models
(``?run=ID``), or of an instance's models approved for use (``?instance=U``, each pair's
current one, or ``approved=newest``) — built by the export's own rules
(:func:`agent.export.matrix.build_matrix`), so a cell is zeroed on the page exactly when
the exported file zeroes it.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, status

from agent.export.matrix import build_matrix
from agent.export.matrix_view import matrix_view
from agent.service.catalog_source import catalog_sources, run_sources
from agent.service.inputs import RefusedInput
from agent.service.monitoring import latest_verdicts
from agent.service.routes.deps import Reader
from agent.service.routes.models import conditions_of
from agent.service.service import Service

__all__ = ["add_matrix_routes"]


def add_matrix_routes(api: APIRouter, service: Service) -> None:
    """Add the matrix route to ``api``.

    Parameters
    ----------
    api
        The API's router (under its prefix).
    service
        The running service (the catalog's database).
    """
    db = service.db

    @api.get("/matrix")
    async def matrix(
        _user: Reader,
        run: Annotated[str | None, Query(max_length=32)] = None,
        instance: Annotated[str | None, Query(max_length=80)] = None,
        approved: Literal["current", "newest"] = "current",
        condition: Annotated[list[str] | None, Query()] = None,
        interval: Annotated[float | None, Query(gt=0, le=86_400)] = None,
    ) -> dict[str, Any]:
        """The model matrix of a run or of an instance's approved models."""
        if (run is None) == (instance is None):
            raise RefusedInput(f"run = {run!r}, instance = {instance!r}: give one of them")
        left_out: tuple[str, ...] = ()
        if run is not None:
            sources, ids = await db.run(lambda s: run_sources(s, run))
            if not sources:
                raise HTTPException(status.HTTP_404_NOT_FOUND, f"run {run} has no models")
            source = f"run {run}"
        else:
            held = conditions_of(condition or [])
            got = await db.run(lambda s: catalog_sources(s, str(instance), approved, held))
            if not got.sources:
                raise HTTPException(
                    status.HTTP_404_NOT_FOUND,
                    f"instance {instance} has no {approved} approved model",
                )
            sources, ids, left_out = got.sources, dict(got.model_ids), got.left_out
            source = f"instance {instance}, each pair's {approved} approved model"
        entries = {(str(e["pv"]), str(e["mv"])): e for s in sources for e in s.document["models"]}

        def built() -> dict[str, Any]:
            return matrix_view(build_matrix(list(sources), interval), entries, ids)

        view = await asyncio.to_thread(built)
        cells = view.get("cells", [])
        ids_shown = [int(c["model_id"]) for c in cells if c.get("model_id") is not None]
        verdicts = await db.run(lambda s: latest_verdicts(s, ids_shown))
        for c in cells:  # the monitoring's latest verdict of each cell's model
            c["monitor"] = verdicts.get(c["model_id"]) if c.get("model_id") is not None else None
        return {"source": source, "left_out": list(left_out), **view}
