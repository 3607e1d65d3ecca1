"""The model matrix and its exports: dmc (read back by a parser written here from the
documented layout, not the exporter's code), csv, mat, control; the CLI's bad inputs."""

from __future__ import annotations

import csv
import json
import math
import pickle
import sys
from pathlib import Path
from typing import Any, TextIO

import control
import numpy as np
import pytest
import scipy.io
import scipy.signal

from agent.cli import main
from agent.errors import ConfigError
from agent.export.matrix import Source, build_matrix, load_source
from agent.identify.models import ProcessModel

TS = 6.0

TIC_FUEL_OLD = ProcessModel("fopdt", 1.5, 48.0, 80.0)
TIC_FUEL = ProcessModel("fopdt", 2.0, 60.0, 90.0)
TIC_FEED = ProcessModel("sopdt", -0.4, 120.0, 150.0, 40.0, 20.0)
O2_FUEL = ProcessModel("fopdt", -0.056, 30.0, 400.0)  # grade D: zeroed
LEVEL_FUEL = ProcessModel("integrating", 0.008, 30.0, 20.0)
O2_AIR = ProcessModel("fopdt", 0.3, 18.0, 25.0)


def _entry(pv: str, mv: str, m: ProcessModel, grade: str = "A", role: str = "mv") -> dict[str, Any]:
    e: dict[str, Any] = {"pv": pv, "mv": mv, **m.to_dict(), "grade": grade, "input": role}
    e["units"] = {"pv": "degC" if pv.startswith("TIC") else "%", "mv": "%"}
    return e


def _doc(run: str, end: str, models: list[dict[str, Any]], scan: float = TS) -> dict[str, Any]:
    return {"schema": "stepagent.models/2", "run": {"id": run, "scan_s": scan, "end": end},
            "models": models}  # fmt: skip


@pytest.fixture
def runs(tmp_path: Path) -> list[Path]:
    """Two run directories: the older one's TIC/FUEL is superseded by the newer one's."""
    old = tmp_path / "run-old"
    new = tmp_path / "run-new"
    old.mkdir()
    new.mkdir()
    (old / "models.json").write_text(json.dumps(_doc("old", "2026-01-01T10:00:00+00:00", [
        _entry("TIC-101.PV", "FUEL", TIC_FUEL_OLD),
        _entry("AIC-103.PV", "FUEL", O2_FUEL, grade="D"),
        _entry("AIC-103.PV", "AIR", O2_AIR, grade="B"),
    ])))  # fmt: skip
    (new / "models.json").write_text(json.dumps(_doc("new", "2026-01-02T10:00:00+00:00", [
        _entry("TIC-101.PV", "FUEL", TIC_FUEL),
        _entry("TIC-101.PV", "FEED", TIC_FEED, grade="B", role="dv"),
        _entry("LIC-7.PV", "FUEL", LEVEL_FUEL, grade="C"),
    ])))  # fmt: skip
    return [new, old]  # the newer first: the newest wins by end time, not by order


# The expected matrix: (CV, independent) -> model (None: zeroed).
EXPECTED: dict[tuple[str, str], ProcessModel | None] = {
    ("TIC-101.PV", "FUEL"): TIC_FUEL,
    ("TIC-101.PV", "FEED"): TIC_FEED,
    ("LIC-7.PV", "FUEL"): LEVEL_FUEL,
    ("AIC-103.PV", "FUEL"): None,
    ("AIC-103.PV", "AIR"): O2_AIR,
}


def _expected_curve(m: ProcessModel | None, n: int, ts: float = TS) -> np.ndarray:
    """Exact discrete step response, held at K from the model's own settling time."""
    if m is None:
        return np.zeros(n)
    y = m.simulate(np.ones(n + 1), ts)[1:]
    if m.type != "integrating":
        y = np.where(ts * np.arange(1, n + 1) >= m.settling_time_s(), m.gain, y)
    return y


def _read_mdl(fh: TextIO) -> dict[str, Any]:
    """A DMCplus .mdl reader written from docs/export.md's layout."""

    def line() -> str:
        return next(fh).rstrip("\n")

    out: dict[str, Any] = {"comment": line()}
    out["files"] = [line() for _ in range(int(line()))]
    ni, nd, nc = int(line()), int(line()), int(line())
    out["interval_min"], out["tss_min"], out["flag"] = float(line()), float(line()), int(line())
    out["ind"] = [line().split()[1:] for _ in range(ni)]
    out["dep"] = [line().split()[1:] for _ in range(nd)]
    out["ramp"], out["gain"], out["curve"], out["include"] = {}, {}, {}, {}
    for dep, *_ in out["dep"]:
        head = line().split()
        assert head[0] == dep
        out["ramp"][dep] = int(head[1])
        for _ in range(10):
            line()
        for ind, *_ in out["ind"]:
            fields = line().split()
            assert fields[0] == ind
            out["gain"][dep, ind], out["include"][dep, ind] = float(fields[-1]), int(fields[-2])
            coeffs: list[float] = []
            while len(coeffs) < nc:
                coeffs += [float(v) for v in line().split()]
            out["curve"][dep, ind] = np.array(coeffs)
    assert fh.read().strip() == ""
    return out


def _n_default() -> int:
    used = [m for m in EXPECTED.values() if m is not None]
    return math.ceil(max(m.settling_time_s() for m in used) / TS)


def test_dmc_file_reads_back_curve_by_curve(runs: list[Path], tmp_path: Path) -> None:
    """Every curve is the model's exact step response held at K (a ramp ramping), zeroed
    curves are zeros and named in the comment, the newest run's model wins."""
    out = tmp_path / "heater.mdl"
    assert main(["export", *map(str, runs), "--format", "dmc", "--out", str(out)]) == 0
    with out.open(encoding="utf-8") as fh:
        mdl = _read_mdl(fh)
    n = _n_default()
    assert mdl["flag"] == 9896
    assert mdl["files"] == [str(p) for p in runs]
    assert [i[0] for i in mdl["ind"]] == ["FUEL", "AIR", "FEED"]  # MVs, then the DV
    assert [i[2] for i in mdl["ind"]] == ["mv", "mv", "dv"]
    assert [d[0] for d in mdl["dep"]] == ["TIC-101.PV", "AIC-103.PV", "LIC-7.PV"]
    assert mdl["interval_min"] == pytest.approx(TS / 60)
    assert mdl["tss_min"] == pytest.approx(n * TS / 60)
    assert mdl["ramp"] == {"TIC-101.PV": 0, "AIC-103.PV": 0, "LIC-7.PV": 1}
    assert "AIC-103.PV/FUEL (grade D)" in mdl["comment"]
    assert "LIC-7.PV/AIR (no model)" in mdl["comment"]
    for (dep, ind), curve in mdl["curve"].items():
        m = EXPECTED.get((dep, ind))
        assert len(curve) == n
        k = 0.0 if m is None else m.gain * (60.0 if m.type == "integrating" else 1.0)
        assert mdl["gain"][dep, ind] == k
        assert mdl["include"][dep, ind] == int(m is not None)
        scale = abs(m.gain) if m is not None else 1.0
        assert np.abs(curve - _expected_curve(m, n)).max() <= 1e-9 * scale, (dep, ind)
        if m is not None and m.type != "integrating":
            assert curve[-1] == m.gain  # held at the gain, not 0.99·K
    ramp = mdl["curve"]["LIC-7.PV", "FUEL"]
    assert np.diff(ramp)[-1] == pytest.approx(LEVEL_FUEL.gain * TS)  # still ramping


def test_csv_columns_of_one_length_with_the_header(runs: list[Path], tmp_path: Path) -> None:
    """The header block carries tag, units, role, grade, gain, deadtime and include."""
    out = tmp_path / "m.csv"
    assert main(["export", *map(str, runs), "--format", "csv", "--out", str(out)]) == 0
    with out.open(encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    tags, head = rows[0], {r[0]: r[1:] for r in rows[1:13]}
    body = np.array([[float(v) for v in r] for r in rows[13:]])
    col = tags.index("TIC-101.PV/FEED") - 1
    assert head["role"][col] == "dv"
    assert head["grade"][col] == "B"
    assert head["cv_units"][col] == "degC"
    assert head["independent_units"][col] == "%"
    assert float(head["gain"][col]) == TIC_FEED.gain
    assert float(head["deadtime_s"][col]) == TIC_FEED.deadtime_s
    zero = tags.index("AIC-103.PV/FUEL") - 1
    assert head["include"][zero] == "0"
    assert head["reason"][zero] == "grade D"
    assert float(head["gain"][zero]) == 0.0
    assert body.shape == (_n_default(), len(tags))
    assert np.isfinite(body).all()
    assert body[:, 0] == pytest.approx(TS * np.arange(1, _n_default() + 1))
    assert body[-1, tags.index("TIC-101.PV/FUEL")] == TIC_FUEL.gain


def test_mat_loads_with_loadmat_and_holds_what_tf_needs(runs: list[Path], tmp_path: Path) -> None:
    """K, deadtime, continuous and exact discrete num/den at the interval, units, grade, role."""
    out = tmp_path / "m.mat"
    assert main(["export", *map(str, runs), "--format", "mat", "--out", str(out)]) == 0
    mat = scipy.io.loadmat(out)
    cvs = [str(c[0]) for c in mat["cvs"].ravel()]
    inds = [str(c[0]) for c in mat["independents"].ravel()]
    assert [str(r[0]) for r in mat["roles"].ravel()] == ["mv", "mv", "dv"]
    assert float(mat["interval_s"].squeeze()) == TS
    for (cv, ind), m in EXPECTED.items():
        i, j = cvs.index(cv), inds.index(ind)
        if m is None:
            assert mat["K"][i, j] == 0.0
            assert mat["include"][i, j] == 0.0
            continue
        assert mat["K"][i, j] == m.gain
        assert mat["deadtime_s"][i, j] == m.deadtime_s
        num, den = m.transfer()
        assert mat["num"][i, j].ravel() == pytest.approx(num)
        assert mat["den"][i, j].ravel() == pytest.approx(den)
        b, a = mat["numd"][i, j].ravel(), mat["dend"][i, j].ravel()
        assert len(b) == len(a)
        y = scipy.signal.lfilter(b, a, np.ones(200))
        assert np.abs(y - m.simulate(np.ones(200), TS)).max() <= 1e-9 * abs(m.gain)
    t = cvs.index("TIC-101.PV")
    assert str(mat["cv_units"].ravel()[t][0]) == "degC"
    assert str(mat["grade"][t, inds.index("FEED")][0]) == "B"


def test_control_format_is_exact_and_keeps_grade_role_secondary(tmp_path: Path) -> None:
    """The discrete system is the exact model at the interval; Padé only when asked."""
    sec = {"sp": "FIC-101.SP", "sp_per_op": 2.5, "units": "m3/h"}
    entry = _entry("TIC-101.PV", "TIC-101.OP", TIC_FUEL) | {"secondary": sec}
    src = tmp_path / "models.json"
    src.write_text(json.dumps(_doc("r", "2026-01-01T00:00:00", [entry])))
    out = tmp_path / "m.pkl"
    assert main(["export", str(src), "--format", "control", "--out", str(out),
                 "--interval", "30"]) == 0  # fmt: skip
    data = pickle.loads(out.read_bytes())
    s = data["systems"]["TIC-101.PV/TIC-101.OP"]
    assert (s["grade"], s["role"], s["secondary"]) == ("A", "mv", sec)
    assert s["with_delay"] is None
    assert s["discrete"].dt == 30.0
    _, y = control.step_response(s["discrete"], T=np.arange(0, 40) * 30.0)
    assert np.abs(np.ravel(y)[1:] - TIC_FUEL.simulate(np.ones(40), 30.0)[1:]).max() < 1e-12
    assert main(["export", str(src), "--format", "control", "--out", str(out),
                 "--pade", "2"]) == 0  # fmt: skip
    padé = pickle.loads(out.read_bytes())["systems"]["TIC-101.PV/TIC-101.OP"]["with_delay"]
    assert float(np.real(control.dcgain(padé))) == pytest.approx(2.0)


def test_cascade_sp_writes_the_primary_per_unit_of_the_secondary_sp(tmp_path: Path) -> None:
    """gain / sp_per_op, the independent named as the secondary's SP."""
    sec = {"sp": "FIC-101.SP", "sp_per_op": 2.5, "units": "m3/h"}
    entry = _entry("TIC-101.PV", "TIC-101.OP", TIC_FUEL) | {"secondary": sec}
    doc = _doc("r", "2026-01-01T00:00:00", [entry])
    m = build_matrix([Source("s", doc)], cascade_sp=True)
    (c,) = m.ordered()
    assert c.independent == "FIC-101.SP"
    assert c.units == ("degC", "m3/h")
    assert c.gain == pytest.approx(2.0 / 2.5)
    assert c.coefficients[-1] == pytest.approx(0.8)
    # A newer model of the same OP without `secondary` borrows the loop's conversion:
    # the OP is not written twice (once as the OP, once as the SP).
    o2 = _entry("AIC-103.PV", "TIC-101.OP", O2_AIR)
    newer = Source("n", _doc("n", "2026-02-01T00:00:00", [o2]))
    both = build_matrix([Source("s", doc), newer], cascade_sp=True)
    assert both.independents == ("FIC-101.SP",)
    assert both.curves[("AIC-103.PV", "FIC-101.SP")].gain == pytest.approx(0.3 / 2.5)
    (plain,) = build_matrix([Source("s", doc)]).ordered()
    assert plain.independent == "TIC-101.OP"
    assert plain.gain == 2.0


def test_interval_and_horizon_rules() -> None:
    """Equal scans: the scan; 6 s and 2 s: 6 s; 6 s and 4 s clash; overrides win; the
    horizon is the slowest *included* curve's settling (a zeroed slow one does not count)."""
    a = Source("a", _doc("a", "2026-01-01T00:00:00", [_entry("T", "F", TIC_FUEL)], scan=6.0))
    b = Source("b", _doc("b", "2026-01-02T00:00:00", [_entry("O", "F", O2_FUEL, "D")], scan=2.0))
    c = Source("c", _doc("c", "2026-01-03T00:00:00", [_entry("T", "G", O2_AIR)], scan=4.0))
    m = build_matrix([a, b])
    assert m.interval_s == 6.0
    assert m.n_coefficients == math.ceil(TIC_FUEL.settling_time_s() / 6.0)
    with pytest.raises(ConfigError, match="scans clash"):
        build_matrix([a, c])
    m = build_matrix([a, c], interval_s=30.0, n_coefficients=40)
    assert (m.interval_s, m.n_coefficients) == (30.0, 40)
    assert m.curves[("T", "F")].coefficients == pytest.approx(
        tuple(_expected_curve(TIC_FUEL, 40, 30.0)), abs=1e-12
    )
    with pytest.raises(ConfigError, match="no source has this model"):
        build_matrix([a], exclude=[("T", "X")])
    excluded = build_matrix([a], exclude=[("T", "F")])
    assert excluded.curves[("T", "F")].reason == "excluded"
    assert set(excluded.curves[("T", "F")].coefficients) == {0.0}


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["missing-run", "--format", "dmc"], "no such run directory or models.json"),
        (["GOOD", "--format", "xls"], "--format"),
        (["GOOD", "GOOD4", "--format", "csv"], "scans clash"),
        (["GOOD", "--format", "csv", "--pade", "2"], "only with --format control"),
        (["GOOD", "--format", "csv", "--exclude", "T/NOPE"], "no source has this model"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    """A missing source, an unknown format, clashing scans: one line, exit 2, no file."""
    good, good4 = tmp_path / "g.json", tmp_path / "g4.json"
    good.write_text(json.dumps(_doc("g", "2026-01-01T00:00:00", [_entry("T", "F", TIC_FUEL)])))
    good4.write_text(json.dumps(_doc("h", "2026-01-01T00:00:00", [_entry("T", "F", TIC_FUEL)], 4)))
    names = {"GOOD": str(good), "GOOD4": str(good4), "missing-run": str(tmp_path / "nope")}
    out = tmp_path / "out.file"
    argv = ["export", *(names.get(x, x) for x in extra), "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert message in err
    assert not out.exists()


def test_a_malformed_source_is_one_message() -> None:
    """An entry without its parameters, or a bad end time, is a ConfigError naming it."""
    bad = _entry("T", "F", TIC_FUEL)
    del bad["lag_s"]
    with pytest.raises(ConfigError, match=r"models\[T/F\]"):
        build_matrix([Source("s", _doc("s", "2026-01-01T00:00:00", [bad]))])
    with pytest.raises(ConfigError, match=r"run\.end"):
        build_matrix([Source("s", _doc("s", "yesterday", [_entry("T", "F", TIC_FUEL)]))])


def test_load_source_takes_a_run_directory_or_the_file(runs: list[Path]) -> None:
    """A run directory means its models.json."""
    assert load_source(runs[0]).document == load_source(runs[0] / "models.json").document


def test_control_without_python_control_is_one_message(
    runs: list[Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """python-control is an extra: without it the control format says how to install it."""
    monkeypatch.setitem(sys.modules, "control", None)  # `import control` raises ImportError
    out = tmp_path / "m.pkl"
    assert main(["export", str(runs[0]), "--format", "control", "--out", str(out)]) == 2
    assert "pip install control" in capsys.readouterr().err
    assert not out.exists()
