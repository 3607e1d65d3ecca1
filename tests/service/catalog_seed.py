"""A model catalog written straight into the database — a run and its models, as
``finish_run`` would leave them — for the tests of approving models, the matrix and the
export from the catalog, which need models and not the test that fitted them."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy.orm import Session

from agent.identify.models import ProcessModel
from agent.service.schema import ModelRow, RunRow

__all__ = ["HEATER", "T0", "Fitted", "entry", "seed_run"]

T0 = datetime(2026, 1, 5, 7, tzinfo=UTC)
HEATER = {"TIC-101": "MAN", "AIC-103": "AUTO"}
TS = 6.0


@dataclass(frozen=True)
class Fitted:
    """One model of a seeded run."""

    pv: str
    mv: str
    model: ProcessModel
    grade: str = "A"
    conditions: Mapping[str, str] = field(default_factory=lambda: dict(HEATER))
    ci95: Mapping[str, tuple[float, float]] | None = None


def entry(f: Fitted) -> dict[str, Any]:
    """A ``models.json`` entry of ``f``: units, a scan, intervals and a covariance (the
    deadtime ±2 s, the lag ±5 s, the gain ±1 % as standard errors)."""
    m = f.model
    sd = {"deadtime_s": 2.0, "lag_s": 5.0, "gain": 0.01 * abs(m.gain)}
    names = list(sd)
    ci = f.ci95 or {k: (getattr(m, k) - 1.96 * s, getattr(m, k) + 1.96 * s) for k, s in sd.items()}
    return {
        "pv": f.pv,
        "mv": f.mv,
        **m.to_dict(),
        "grade": f.grade,
        "input": "mv",
        "units": {"pv": "degC" if f.pv.startswith("TIC") else "%", "mv": "%"},
        "ci95": {k: list(v) for k, v in ci.items()},
        "covariance": {
            "parameters": names,
            "matrix": [[sd[a] ** 2 if a == b else 0.0 for b in names] for a in names],
        },
        "fit": {"ts_s": TS},
        "conditions": dict(f.conditions),
    }


def seed_run(
    session: Session,
    run_id: str,
    models: Sequence[Fitted],
    *,
    instance: str = "unit-a",
    hour: int = 0,
) -> list[int]:
    """A DONE run of ``instance`` and its models in the catalog; their ids."""
    at = T0 + timedelta(hours=hour)
    session.add(
        RunRow(
            id=run_id,
            instance=instance,
            plan="heater_tic101_open_loop",
            trigger="manual",
            requested_by="op",
            state="DONE",
            reason="",
            created_at=at,
            ended_at=at,
            returns=[],
            progress={},
        )
    )
    session.flush()
    rows = [
        ModelRow(
            run_id=run_id,
            instance=instance,
            pv=f.pv,
            mv=f.mv,
            type=f.model.type,
            gain=f.model.gain,
            deadtime_s=f.model.deadtime_s,
            lag_s=f.model.lag_s,
            grade=f.grade,
            conditions=dict(f.conditions),
            doc=entry(f),
            created_at=at,
        )
        for f in models
    ]
    session.add_all(rows)
    session.flush()
    return [r.id for r in rows]
