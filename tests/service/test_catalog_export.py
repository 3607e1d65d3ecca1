"""``stepagent export --catalog --instance U``, on SQLite and PostgreSQL: each pair's
current approved model (or, with ``--approved newest``, its newest approved one) from the
service's database, read back from the file written; a pair without one left out, and
said; another instance's models never in it."""

from __future__ import annotations

import csv
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from agent.cli import main
from agent.export.matrix import held_response
from agent.identify.models import ProcessModel
from agent.service.db import Database
from agent.service.model_use import approve_model, withdraw_model

from .catalog_seed import TS, Fitted, seed_run

TIC, OP, O2, FEED = "TIC-101.PV", "TIC-101.OP", "AIC-103.PV", "FEED"
OLD = ProcessModel("fopdt", 2.0, 60.0, 90.0)
NEW = ProcessModel("fopdt", 2.1, 54.0, 95.0)
O2_D = ProcessModel("fopdt", -0.05, 30.0, 400.0)
OTHER_UNIT = ProcessModel("fopdt", 9.0, 10.0, 20.0)


def _seed(database: Database) -> dict[str, int]:
    """Run r1 (TIC, a grade-D O2), r2 (TIC again, and FEED never approved), unit-b's r3;
    TIC's r1 model approved then superseded by r2's, the O2 approved, unit-b's approved."""
    now = datetime(2026, 1, 6, tzinfo=UTC)
    with database.session() as s:
        tic1, o2 = seed_run(s, "r1", [Fitted(TIC, OP, OLD), Fitted(O2, OP, O2_D, "D")])
        tic2, feed = seed_run(s, "r2", [Fitted(TIC, OP, NEW), Fitted(TIC, FEED, OLD)], hour=1)
        (b,) = seed_run(s, "r3", [Fitted(TIC, OP, OTHER_UNIT)], instance="unit-b", hour=2)
    for model in (tic1, tic2, o2, b):
        with database.session() as s:
            assert approve_model(s, model, "eng", now) is not None
    return {"tic1": tic1, "tic2": tic2, "o2": o2, "feed": feed}


def _export(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch, *more: str
) -> tuple[dict[str, dict[str, str]], dict[str, np.ndarray]]:
    """Export unit-a's catalog as csv; its header (key -> column -> value) and curves."""
    monkeypatch.setenv("STEPAGENT_DATABASE_URL", db_url)
    monkeypatch.setenv("STEPAGENT_DATA_DIR", str(tmp_path / "data"))
    out = tmp_path / "m.csv"
    argv = ["export", "--catalog", "--instance", "unit-a", "--format", "csv", "--out", str(out)]
    assert main([*argv, *more]) == 0
    with out.open(encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    tags = rows[0][1:]
    head = {r[0]: dict(zip(tags, r[1:], strict=True)) for r in rows[1:13]}
    body = np.array([[float(v) for v in r[1:]] for r in rows[13:]])
    return head, {t: body[:, i] for i, t in enumerate(tags)}


def test_the_export_takes_each_pairs_current_approved_model(
    database: Database, db_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    """TIC from r2 (current; r1's superseded), the O2 zeroed for its grade D though
    approved, FEED left out (never approved) and said, unit-b's model not in it; each
    curve the model's exact step response at the scan, held at its gain."""
    ids = _seed(database)
    head, curves = _export(tmp_path, db_url, monkeypatch)
    said = capsys.readouterr().out
    assert sorted(curves) == [f"{O2}/{OP}", f"{TIC}/{OP}"]
    tic = f"{TIC}/{OP}"
    assert (head["run"][tic], float(head["gain"][tic]), head["include"][tic]) == ("r2", 2.1, "1")
    n = len(curves[tic])
    assert n == int(np.ceil(NEW.settling_time_s() / TS - 1e-9))
    assert np.abs(curves[tic] - held_response(NEW, TS, n)).max() <= 1e-12
    zero = f"{O2}/{OP}"
    assert (head["include"][zero], head["reason"][zero], set(curves[zero])) == (
        "0",
        "grade D",
        {0.0},
    )
    assert f"used {TIC}/{OP}: model {ids['tic2']} of run r2, approved by eng" in said
    assert "(current)" in said
    assert f"left out {TIC}/{FEED}: no current approved model (models {ids['feed']})" in said


def test_newest_approved_and_a_withdrawn_model(
    database: Database, db_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    """TIC's current model withdrawn: the current export leaves TIC out; with
    ``--approved newest`` it takes r1's model, approved and superseded, and says so."""
    ids = _seed(database)
    with database.session() as s:
        assert withdraw_model(s, ids["tic2"], "eng", datetime(2026, 1, 7, tzinfo=UTC))
    _head, curves = _export(tmp_path, db_url, monkeypatch)
    assert f"{TIC}/{OP}" not in curves
    assert f"left out {TIC}/{OP}: no current approved model" in capsys.readouterr().out
    head, curves = _export(tmp_path, db_url, monkeypatch, "--approved", "newest")
    assert head["run"][f"{TIC}/{OP}"] == "r1"
    assert float(head["gain"][f"{TIC}/{OP}"]) == OLD.gain
    said = capsys.readouterr().out
    assert f"used {TIC}/{OP}: model {ids['tic1']} of run r1" in said
    assert "(newest approved)" in said


def test_bad_catalog_input_is_one_line(
    database: Database, db_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    """No instance, an unknown choice, run directories beside --catalog, an instance
    without approved models: one line each, exit 2."""
    monkeypatch.setenv("STEPAGENT_DATABASE_URL", db_url)
    monkeypatch.setenv("STEPAGENT_DATA_DIR", str(tmp_path / "data"))
    out = ["--format", "csv", "--out", str(tmp_path / "m.csv")]
    for argv, want in [
        (["--catalog"], "--catalog needs the instance"),
        (["--catalog", "--instance", "unit-a", "--approved", "best"], "not current or newest"),
        (["--catalog", "--instance", "unit-a", str(tmp_path)], "not with --catalog"),
        (["--catalog", "--instance", "unit-z"], "no approved model of this instance"),
        ([], "give run directories or --catalog"),
    ]:
        assert main(["export", *argv, *out]) == 2
        err = capsys.readouterr().err  # beside the log's lines, one message
        said = [line for line in err.splitlines() if line.startswith("stepagent: ")]
        assert len(said) == 1, err
        assert want in said[0], err
    assert not (tmp_path / "m.csv").exists()
