"""``stepagent run``, ``recover``, ``fit RUN_DIR`` and ``demo``: bad input is one clear
line and nothing half-written; the demo does the whole job."""

from __future__ import annotations

import asyncio
import json
import logging
import os
import sys
from pathlib import Path

import pytest
import yaml
from pydantic import SecretStr

from agent.cli import main
from agent.sim import Plant, SimServer, load_plant_file

from ..conftest import SERVER_TIMEOUT, free_port
from ..run.harness import run_dirs


def no_runs(runs: Path) -> bool:
    """No run directory was made under ``runs``."""
    return not runs.exists() or not run_dirs(runs)


ROOT = Path(__file__).resolve().parents[2]
PLAN = ROOT / "config" / "plans" / "heater_tic101_open_loop.yaml"


@pytest.fixture(autouse=True)
def data_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("STEPAGENT_DATA_DIR", str(tmp_path / "data"))
    return tmp_path / "data"


def _plan(tmp_path: Path, **server: object) -> Path:
    data = yaml.safe_load(PLAN.read_text())
    data["server"] = {"policy": "None", "mode": "None", "username": None, **server}
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("stepagent: ")]
    assert len(lines) == 1, err
    return lines[0]


def test_a_malformed_plan_is_one_line_and_nothing_written(
    tmp_path: Path, data_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A plan whose limits are inverted names the field and value; no run directory."""
    data = yaml.safe_load(PLAN.read_text())
    data["mvs"][0]["low"] = 70.0
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    assert main(["run", str(bad), "--approve-as", "me", "--yes"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "mvs.0" in line
    assert "70" in line
    assert no_runs(data_dir / "runs")


def test_a_plan_not_approved_at_the_prompt_is_not_run(
    tmp_path: Path,
    data_dir: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Anything but 'yes' at the approval prompt ends it before any connection."""
    monkeypatch.setattr("builtins.input", lambda _prompt: "no")
    assert main(["run", str(_plan(tmp_path)), "--approve-as", "me"]) == 2
    assert "not approved" in _one_line(capsys.readouterr().err)
    assert no_runs(data_dir / "runs")


@pytest.mark.parametrize("hours", ["nan", "-1", "0", "inf"])
def test_a_bad_approval_lifetime_is_refused_before_anything(
    tmp_path: Path,
    hours: str,
    data_dir: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """--valid-for that is not a positive number of hours is one line, before the prompt."""

    def never(*_args: object) -> object:
        raise AssertionError("went on past the arguments")

    monkeypatch.setattr("builtins.input", never)
    monkeypatch.setattr("agent.cli.run.dcs_client", never)
    args = ["run", str(_plan(tmp_path)), "--approve-as", "me", "--valid-for", hours]
    assert main(args) == 2
    line = _one_line(capsys.readouterr().err)
    assert "--valid-for" in line
    assert hours in line
    assert not (data_dir / "runs").exists()


def test_a_server_that_is_not_there_is_one_line(
    tmp_path: Path, data_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """No server on the endpoint: one line naming it, exit 2, no run directory."""
    endpoint = f"opc.tcp://127.0.0.1:{free_port()}/stepagent/sim"
    assert (
        main(["run", str(_plan(tmp_path, endpoint=endpoint)), "--approve-as", "me", "--yes"]) == 2
    )
    line = _one_line(capsys.readouterr().err)
    assert endpoint in line
    assert "cannot connect" in line
    assert no_runs(data_dir / "runs")


@pytest.mark.parametrize("command", [["check"], ["run", "--approve-as", "me", "--yes"]])
def test_an_unset_password_is_named_before_connecting(
    tmp_path: Path,
    command: list[str],
    data_dir: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A plan with a user and no STEPAGENT_OPCUA_PASSWORD names both; nothing connects."""
    monkeypatch.delenv("STEPAGENT_OPCUA_PASSWORD", raising=False)
    endpoint = f"opc.tcp://127.0.0.1:{free_port()}/stepagent/sim"
    plan = _plan(
        tmp_path,
        endpoint=endpoint,
        policy="Basic256Sha256",
        mode="SignAndEncrypt",
        username="operator",
    )
    assert main([command[0], str(plan), *command[1:]]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "STEPAGENT_OPCUA_PASSWORD" in line
    assert "'operator'" in line
    assert "cannot connect" not in line
    assert not data_dir.exists()


async def _agent(tmp_path: Path, *args: str, password: str | None = None) -> tuple[int, str]:
    env = {**os.environ, "STEPAGENT_DATA_DIR": str(tmp_path / "data")}
    if password is not None:
        env["STEPAGENT_OPCUA_PASSWORD"] = password
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "agent.cli", *args, env=env,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    _out, err = await proc.communicate()
    assert proc.returncode is not None
    return proc.returncode, err.decode()


@pytest.mark.asyncio
@pytest.mark.integration
async def test_a_wrong_password_is_one_line_and_nothing_written(tmp_path: Path) -> None:
    """The secure server refuses the login: one line, exit 2, no run directory."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    srv = SimServer(
        plant,
        port=free_port(),
        lockstep=True,
        users={"operator": SecretStr("the-right-one-42")},
        pki_dir=tmp_path / "sim-pki",
    )
    plan = _plan(
        tmp_path,
        endpoint=srv.endpoint,
        policy="Basic256Sha256",
        mode="SignAndEncrypt",
        username="operator",
        trust_on_first_use=True,
    )
    async with asyncio.timeout(SERVER_TIMEOUT * 2), srv:
        code, err = await _agent(
            tmp_path, "run", str(plan), "--approve-as", "me", "--yes", password="wrong"
        )
    assert code == 2
    assert "wrong user or password" in _one_line(err)
    assert no_runs(tmp_path / "data" / "runs")


@pytest.mark.asyncio
@pytest.mark.integration
async def test_an_unknown_tag_is_one_line_and_nothing_written(tmp_path: Path) -> None:
    """A CV the server does not have is named before a run directory is made."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    srv = SimServer(plant, port=free_port(), lockstep=True, allow_insecure=True)
    data = yaml.safe_load(_plan(tmp_path, endpoint=srv.endpoint).read_text())
    data["cvs"].append({"tag": "TIC-999.PV", "low": 0.0, "high": 1.0})
    plan = tmp_path / "unknown.yaml"
    plan.write_text(yaml.safe_dump(data))
    async with asyncio.timeout(SERVER_TIMEOUT * 2), srv:
        code, err = await _agent(tmp_path, "run", str(plan), "--approve-as", "me", "--yes")
    assert code == 2
    line = _one_line(err)
    assert "TIC-999.PV" in line
    assert "no such node" in line
    assert no_runs(tmp_path / "data" / "runs")


def test_recover_with_nothing_unfinished_says_so(capsys: pytest.CaptureFixture[str]) -> None:
    """No unfinished run: nothing to do, exit 0."""
    assert main(["recover"]) == 0
    assert "no unfinished runs" in capsys.readouterr().out


def test_fit_of_a_directory_that_is_no_run_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``stepagent fit DIR`` of an empty directory says what is missing."""
    assert main(["fit", str(tmp_path)]) == 2
    assert "plan.json" in _one_line(capsys.readouterr().err)


def test_the_demo_runs_both_tests_and_writes_their_run_directories(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The README's main command: two DONE runs with models, reports and summaries; the
    asyncua log level it quietens for itself is the process's as before afterwards (a
    later test in the same worker once found asyncua's warnings silenced)."""
    out = tmp_path / "demo"
    before = logging.getLogger("asyncua").level
    assert main(["demo", "--out", str(out)]) == 0
    assert logging.getLogger("asyncua").level == before
    printed = capsys.readouterr().out
    runs = run_dirs(out)
    assert len(runs) == 2
    for rd in runs:
        assert str(rd) in printed
        doc = json.loads((rd / "models.json").read_text())
        tic = next(m for m in doc["models"] if m["pv"] == "TIC-101.PV")
        assert tic["mv"] == "TIC-101.OP"
        assert tic["gain"] == pytest.approx(1.6, rel=0.10)  # AIC-103 in AUTO
        assert (rd / "report.png").stat().st_size > 10_000
    assert "TIC-101 open loop" in printed
    assert "TIC-101 closed loop" in printed
    # stepagent fit RUN_DIR re-fits a finished run
    assert main(["fit", str(runs[0]), "--model", "fopdt", "--json"]) == 0
    refit = json.loads(capsys.readouterr().out)
    assert refit["schema"] == "stepagent.models/2"
    assert {m["type"] for m in refit["models"]} == {"fopdt"}


def test_approve_then_run_verifies_the_approval_from_disk(
    tmp_path: Path, data_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`stepagent approve PLAN --as NAME --yes` stores a signed approval; after one limit
    of the plan file is edited, `stepagent run PLAN` refuses it in one line before any
    connection, and nothing is written."""
    plan = _plan(tmp_path, endpoint="opc.tcp://127.0.0.1:1/none")
    assert main(["approve", str(plan), "--as", "J. Operator", "--yes", "--valid-for", "2"]) == 0
    out = capsys.readouterr().out
    assert "approved by J. Operator until" in out
    (stored,) = (data_dir / "approvals").glob("*.json")
    doc = json.loads(stored.read_text())
    assert doc["approved_by"] == "J. Operator"
    assert doc["envelope"]["mvs"][0] == {
        "node": "TIC-101.OP",
        "low": 40.0,
        "high": 60.0,
        "max_move": 10.0,
    }
    assert doc["signature"]
    plan.write_text(plan.read_text().replace("high: 60.0", "high: 61.0"))
    assert main(["run", str(plan)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "has no approval" in line
    assert "stepagent approve" in line
    assert no_runs(data_dir / "runs")


def test_a_tampered_stored_approval_is_refused_before_connecting(
    tmp_path: Path, data_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Widening the MV's high limit inside the stored approval breaks its signature."""
    plan = _plan(tmp_path, endpoint="opc.tcp://127.0.0.1:1/none")
    assert main(["approve", str(plan), "--as", "J. Operator", "--yes"]) == 0
    (stored,) = (data_dir / "approvals").glob("*.json")
    doc = json.loads(stored.read_text())
    doc["envelope"]["mvs"][0]["high"] = 75.0
    stored.write_text(json.dumps(doc))
    assert main(["run", str(plan)]) == 2
    assert "does not verify" in _one_line(capsys.readouterr().err)


@pytest.mark.asyncio
@pytest.mark.integration
async def test_run_recovers_another_plans_dead_run_through_that_plans_own_tag_map(
    tmp_path: Path,
) -> None:
    """Unit 1's run died with TIC-101.OP moved to 54. ``stepagent run`` of unit 2 (its
    tag map pointing TIC-101's parameters at FIC-101's nodes) leaves it alone through its
    own client and recovers it through a client of unit 1's plan: the OP back at its
    value before the test, before unit 2's own run (whose gate then refuses FIC-101,
    which is in CAS, not MAN)."""
    from agent.run import ApprovalKeys

    from ..run.deadrun import dead_run
    from ..run.harness import open_loop_plant, rig

    runs = tmp_path / "data" / "runs"
    keys = ApprovalKeys.load_or_create(tmp_path / "data" / "keys")
    async with asyncio.timeout(SERVER_TIMEOUT * 4), rig(open_loop_plant()) as r:
        unit1 = r.plan("heater_tic101_open_loop.yaml")
        dead = await dead_run(r, runs, unit1, keys=keys, arm=False)
        data = yaml.safe_load(_plan(tmp_path, endpoint=r.server.endpoint).read_text())
        data["name"] = "unit 2 heater outlet"
        data["tags"] = {f"TIC-101.{p}": f"FIC-101.{p}" for p in ("OP", "PV", "SP", "MODE")}
        unit2 = tmp_path / "unit2.yaml"
        unit2.write_text(yaml.safe_dump(data))
        env = {**os.environ, "STEPAGENT_DATA_DIR": str(tmp_path / "data")}
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "agent.cli", "run", str(unit2), "--approve-as", "me",
            "--yes", "--lockstep", env=env,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        )  # fmt: skip
        out, err = await proc.communicate()
        op = r.plant.value("TIC-101.OP")
    said = out.decode()
    assert f"left alone {dead.rd.path}: its plan maps its tags onto other nodes" in said, (
        said + err.decode()
    )
    assert f"recovered {dead.rd.path}" in said
    assert op == pytest.approx(dead.initial)


@pytest.mark.asyncio
@pytest.mark.integration
async def test_check_names_a_node_the_server_does_not_have(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``stepagent check`` of another plant's plan (TIC-601) against the heater: one
    plain line naming the node the server does not have, exit 2."""
    from ..run.harness import open_loop_plant, rig

    async with asyncio.timeout(SERVER_TIMEOUT * 4), rig(open_loop_plant()) as r:
        data = yaml.safe_load(
            (ROOT / "config" / "plans" / "pure_deadtime_open_loop.yaml").read_text()
        )
        data["server"] = {
            "endpoint": r.server.endpoint,
            "policy": "None",
            "mode": "None",
            "username": None,
        }
        path = tmp_path / "other_plant.yaml"
        path.write_text(yaml.safe_dump(data))
        code = await asyncio.to_thread(main, ["check", str(path)])
    line = _one_line(capsys.readouterr().err)
    assert code == 2
    assert line.startswith("stepagent: nodes TIC-601.PV, "), line
    assert "do not exist on this server" in line
    assert "source timestamps" not in line
