"""One current model per pair, kept by the database on both backends: two engineers
approving two models of one pair at the same moment — each having seen no current model —
cannot both commit; a second current row of a pair is refused however it is written."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from agent.identify.models import ProcessModel
from agent.service.db import Database
from agent.service.model_use import approve_model, pair_digest
from agent.service.schema import ModelRow

from .catalog_seed import Fitted, seed_run

NOW = datetime(2026, 1, 6, tzinfo=UTC)
TIC = Fitted("TIC-101.PV", "TIC-101.OP", ProcessModel("fopdt", 2.0, 60.0, 90.0))


def _two_of_one_pair(database: Database) -> tuple[int, int]:
    with database.session() as s:
        a, b = seed_run(s, "r1", [TIC, TIC])
    return a, b


def test_two_approvals_at_once_cannot_both_commit(database: Database) -> None:
    """Both read the pair without a current model; the first commits, the second is
    refused (the route answers it 409) and the first stays the pair's current model."""
    a, b = _two_of_one_pair(database)
    with Session(database.engine) as first, Session(database.engine) as second:
        assert approve_model(first, a, "eng1", NOW) is not None
        assert approve_model(second, b, "eng2", NOW) is not None
        first.commit()
        with pytest.raises(IntegrityError):
            second.commit()
    with database.session() as s:
        current = [r.id for r in s.query(ModelRow) if r.current_pair is not None]
        assert current == [a]


def test_a_second_current_row_of_a_pair_is_refused(database: Database) -> None:
    a, b = _two_of_one_pair(database)
    with database.session() as s:
        assert approve_model(s, a, "eng", NOW) is not None
    with Session(database.engine) as s:
        row = s.get(ModelRow, b)
        assert row is not None
        row.current_pair = pair_digest(row)
        with pytest.raises(IntegrityError):
            s.commit()
