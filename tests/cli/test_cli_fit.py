"""``stepagent fit``: CSV and parquet in, a summary or one JSON object out."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from agent.cli import main
from agent.identify import ProcessModel

from ..identify.signals import prbs

TRUE = ProcessModel("fopdt", 2.0, 267.0, 186.0)


def frame(n: int = 1500) -> pd.DataFrame:
    u = 50.0 + prbs(n, 8, 5.0)
    y = 350.0 + TRUE.simulate(u - 50.0, 6.0) + np.random.default_rng(0).normal(0, 0.25, n)
    t = pd.date_range("2026-01-05T06:00:00Z", periods=n, freq="6s")
    return pd.DataFrame(
        {"time": t.strftime("%Y-%m-%dT%H:%M:%SZ"), "TIC-101.OP": u, "TIC-101.PV": y}
    )


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_fit_json_from_csv_and_parquet(
    tmp_path: Path, suffix: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """A historian export fits to the true model and prints the documented JSON keys."""
    path = tmp_path / f"export{suffix}"
    df = frame()
    if suffix == ".csv":
        df.to_csv(path, index=False)
    else:
        df.to_parquet(path)
    args = [str(path), "--mv", "TIC-101.OP", "--pv", "TIC-101.PV", "--time-col", "time"]
    assert main(["fit", *args, "--json", "--model", "fopdt"]) == 0
    out = json.loads(capsys.readouterr().out)
    (model,) = out["models"]
    assert model["pv"] == "TIC-101.PV"
    assert model["mv"] == "TIC-101.OP"
    assert model["type"] == "fopdt"
    assert model["gain"] == pytest.approx(2.0, rel=0.02)
    assert model["deadtime_s"] == pytest.approx(267.0, rel=0.02)
    assert model["lag_s"] == pytest.approx(186.0, rel=0.03)
    assert set(model["ci95"]) == {"gain", "deadtime_s", "lag_s"}
    assert model["grade"] in "AB"
    assert isinstance(model["warnings"], list)


def test_fit_summary_is_readable(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Without --json: a few lines with the structure, the figures and the grade."""
    path = tmp_path / "export.csv"
    frame(800).to_csv(path, index=False)
    args = ["fit", str(path), "--mv", "TIC-101.OP", "--pv", "TIC-101.PV", "--ts", "6"]
    assert main([*args, "--time-unit", "s"]) == 0
    out = capsys.readouterr().out
    assert "TIC-101.PV against TIC-101.OP: FOPDT" in out
    assert "chosen because" in out
    assert "deadtime" in out
    assert " s " in out
    assert "grade" in out


@pytest.mark.parametrize(
    ("write", "args", "expect"),
    [
        (None, ["--mv", "TIC-101.OP", "--pv", "TIC-101.PV", "--ts", "6"], "no such file"),
        ("ok", ["--mv", "OP", "--pv", "TIC-101.PV", "--ts", "6"], "no such column"),
        ("ok", ["--mv", "TIC-101.OP", "--pv", "TIC-101.PV"], "give a time column"),
        ("text", ["--mv", "TIC-101.OP", "--pv", "TIC-101.PV", "--ts", "6"], "not numeric"),
        ("gap", ["--mv", "TIC-101.OP", "--pv", "TIC-101.PV", "--time-col", "time"], "irregular"),
        ("flat", ["--mv", "TIC-101.OP", "--pv", "TIC-101.PV", "--ts", "6"], "never moves"),
        ("huge", ["--mv", "TIC-101.OP", "--pv", "TIC-101.PV", "--ts", "6"], "1e+202"),
    ],
)
def test_bad_data_gets_one_line(
    tmp_path: Path,
    write: str | None,
    args: list[str],
    expect: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Missing files, unknown columns, text, irregular times, no movement, absurd values:
    one line, exit 2."""
    path = tmp_path / "data.csv"
    df = frame(300)
    if write == "text":
        df["TIC-101.PV"] = df["TIC-101.PV"].astype(object)
        df.loc[5, "TIC-101.PV"] = "I/O Timeout"  # an export's error text, not a gap
    elif write == "gap":
        df = df.drop(index=range(100, 110))
    elif write == "flat":
        df["TIC-101.OP"] = 50.0
    elif write == "huge":
        df.loc[150, "TIC-101.PV"] = 1e202
    if write is not None:
        df.to_csv(path, index=False)
    assert main(["fit", str(path), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert expect in err[0]


@pytest.mark.parametrize(
    "args",
    [["--ts", "6"], ["--time-col", "time"]],
    ids=["ts", "time-col"],
)
def test_a_header_only_csv_is_one_line(
    tmp_path: Path, args: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    """A CSV with its columns but no rows is refused in one line saying it has no rows."""
    path = tmp_path / "header.csv"
    frame(30).head(0).to_csv(path, index=False)
    assert main(["fit", str(path), "--mv", "TIC-101.OP", "--pv", "TIC-101.PV", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("stepagent: ")
    assert "no rows" in err[0]


def test_a_csv_above_the_size_limit_is_refused_before_reading(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A CSV larger than the cap is refused in one line naming the limit and parquet, unread."""
    path = tmp_path / "export.csv"
    frame(300).to_csv(path, index=False)
    monkeypatch.setattr("agent.records.datafile.MAX_CSV_BYTES", 1000)

    def never(*_args: object, **_kwargs: object) -> pd.DataFrame:
        raise AssertionError("the file was read")

    monkeypatch.setattr("agent.records.datafile.pd.read_csv", never)
    args = ["fit", str(path), "--mv", "TIC-101.OP", "--pv", "TIC-101.PV", "--ts", "6"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "above the limit" in err[0]
    assert "parquet" in err[0]


@pytest.mark.parametrize("ts", ["nan", "-6", "0"])
def test_a_bad_sample_interval_names_ts(
    tmp_path: Path, ts: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """--ts that is not a positive number of seconds is one line naming --ts and the value."""
    path = tmp_path / "export.csv"
    frame(300).to_csv(path, index=False)
    assert main(["fit", str(path), "--mv", "TIC-101.OP", "--pv", "TIC-101.PV", "--ts", ts]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "--ts" in err[0]
    assert ts in err[0]
    assert "positive" in err[0]


PLAN = Path(__file__).resolve().parents[2] / "config" / "plans" / "pure_deadtime_open_loop.yaml"


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        ([], "give a run directory, a file or --history"),
        (["--history", str(PLAN), "--end", "2026-01-05T07:00"], "--start"),
        (["--history", str(PLAN), "--start", "yesterday", "--end", "2026-01-05"], "ISO 8601"),
        (
            ["--history", str(PLAN), "--start", "2026-01-05T07:00", "--end", "2026-01-05T06:00"],
            "must be after --start",
        ),
        (
            [
                *("--history", str(PLAN), "--start", "2026-01-05T06:00"),
                *("--end", "2026-01-05T07:00", "--exclude", "2026-01-05T06:30"),
            ],
            "START/END",
        ),
        (
            [
                *(
                    "--history",
                    str(PLAN),
                    "--start",
                    "2026-01-05T06:00",
                    "--end",
                    "2026-01-05T07:00",
                ),
                "--max-hold-s",
                "-3",
            ],
            "--max-hold-s",
        ),
        (["--history", str(PLAN), "--window", "2026-01-05T07:00/2026-01-05T06:00"], "--window"),
    ],
    ids=["nothing", "no-start", "bad-time", "reversed", "bad-exclude", "bad-hold", "bad-window"],
)
def test_bad_history_arguments_get_one_line_before_any_connection(
    args: list[str], expect: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """A window or a slice that is not two ISO times in order: one line, exit 2, and no
    server asked (the plan's endpoint has none)."""
    assert main(["fit", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert expect in err[0]


def test_several_run_directories_need_out(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    assert main(["fit", str(tmp_path / "a"), str(tmp_path / "b")]) == 2
    assert "--out" in capsys.readouterr().err


def test_missing_cells_are_gaps_and_the_fit_goes_on_around_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Blank and ``n/a`` PV cells are not fitted; an MV missing for a while splits the
    record into two segments (the second's first deadtimes not fitted either): the true
    model all the same."""
    df = frame()
    df["TIC-101.PV"] = df["TIC-101.PV"].astype(object)
    df.loc[200:230, "TIC-101.PV"] = ""
    df.loc[400, "TIC-101.PV"] = "n/a"
    df["TIC-101.OP"] = df["TIC-101.OP"].astype(object)
    df.loc[700:720, "TIC-101.OP"] = ""
    path = tmp_path / "gappy.csv"
    df.to_csv(path, index=False)
    args = ["fit", str(path), "--mv", "TIC-101.OP", "--pv", "TIC-101.PV", "--time-col", "time"]
    assert main([*args, "--model", "fopdt", "--json"]) == 0
    (model,) = json.loads(capsys.readouterr().out)["models"]
    assert model["gain"] == pytest.approx(TRUE.gain, rel=0.02)
    assert model["deadtime_s"] == pytest.approx(TRUE.deadtime_s, abs=6.0)
    assert model["fit"]["n_samples"] < len(df) - 21 - 32
