"""Integration: the pre-test gate and the DCS read side against the simulated server."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio
import yaml
from pydantic import SecretStr

from agent.checks import Status
from agent.checks.gate import GateReport, run_gate
from agent.cli import main
from agent.dcs.client import DcsClient
from agent.errors import TransportError, UnknownNodeError
from agent.plan import Plan, parse_plan
from agent.sim import Mode, Plant, SimServer, load_plant_file

from ..conftest import free_port, serving

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]
TIMEOUT = 60.0
ROOT = Path(__file__).resolve().parents[2]


def plan_for(name: str, srv: SimServer, **changes: Any) -> Plan:
    data: dict[str, Any] = yaml.safe_load((ROOT / "config" / "plans" / f"{name}.yaml").read_text())
    data["server"] = {"endpoint": srv.endpoint, "policy": "None", "mode": "None", "username": None}
    data.update(changes)
    return parse_plan(data, name)


@pytest_asyncio.fixture
async def heater() -> AsyncIterator[SimServer]:
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    plant.advance(1800.0)
    srv = SimServer(plant, port=free_port(), lockstep=True, allow_insecure=True)
    async for s in serving(srv):
        yield s


async def gate(plan: Plan) -> GateReport:
    client = DcsClient(plan.server.endpoint, plan.server.namespace_uri, policy="None", mode="None")
    async with asyncio.timeout(TIMEOUT), client:
        return await run_gate(plan, client)


def failed(report: GateReport, check: str, tag: str | None = None) -> list[str]:
    return [
        r.message
        for r in report.results
        if r.status is Status.FAIL and r.check == check and (tag is None or r.tag == tag)
    ]


async def test_the_heater_as_shipped_is_go(heater: SimServer) -> None:
    """Closed-loop plan on the shipped heater: every check passes, GO."""
    report = await gate(plan_for("heater_tic101_closed_loop", heater))
    assert report.go, report.table()
    checks = {r.check for r in report.results}
    assert {
        "mode",
        "steady-state",
        "oscillation",
        "compression",
        "health-frozen",
        "health-range",
        "room-to-move",
    } <= checks


async def test_wrong_mode_fails_until_the_operator_changes_it(heater: SimServer) -> None:
    """Open-loop plan needs TIC-101 in MAN: NO-GO in AUTO, GO once the operator switches."""
    plan = plan_for("heater_tic101_open_loop", heater)
    report = await gate(plan)
    assert not report.go
    assert failed(report, "mode", "TIC-101") == ["TIC-101 is in AUTO; the plan needs MAN"]
    assert heater.plant.set_mode_as_operator("TIC-101", Mode.MAN).name == "OK"
    await heater.advance(1200.0)
    assert (await gate(plan)).go


async def test_a_ramping_loop_fails_steady_state(heater: SimServer) -> None:
    """Ten minutes after an OP move the PV still moves: steady state FAILs."""
    heater.plant.set_mode_as_operator("TIC-101", Mode.MAN)
    await heater.advance(1200.0)
    heater.plant.write("TIC-101.OP", 52.0)
    await heater.advance(600.0)
    report = await gate(plan_for("heater_tic101_open_loop", heater))
    assert failed(report, "steady-state", "TIC-101.PV")


async def test_compression_on_fails_and_off_passes(heater: SimServer) -> None:
    """Switching the historian's compression on for the PV makes the gate NO-GO."""
    from agent.sim.compression import CompressionSpec

    await heater.set_compression("TIC-101.PV", CompressionSpec(True, 0.5, 1.0))
    await heater.advance(1200.0)
    report = await gate(plan_for("heater_tic101_closed_loop", heater))
    assert failed(report, "compression", "TIC-101.PV")
    assert not failed(report, "compression", "FI-102.PV")


async def test_frozen_and_bad_tags_fail_health(heater: SimServer) -> None:
    """A frozen CV and a PV with bad status each FAIL instrument health (one status line
    per tag); a frozen DV is a warning, not a NO-GO."""
    heater.plant.freeze("FI-102.PV", True)
    heater.plant.freeze("TIC-101.PV", True)
    await heater.advance(3600.0)  # longer than the window (the closed loop's settling)
    heater.plant.set_bad("AIC-103.PV", True)
    await heater.advance(60.0)
    plan = plan_for("heater_tic101_closed_loop", heater)
    plan = parse_plan({**plan.model_dump(mode="json"), "dvs": ["FI-102.PV", "AIC-103.PV"]}, "p")
    report = await gate(plan)
    (stuck,) = failed(report, "health-frozen", "TIC-101.PV")
    assert stuck.startswith("TIC-101.PV has not changed over the window (0); before it, it ")
    assert stuck.endswith("% of scans: stuck since")
    assert not failed(report, "health-frozen", "FI-102.PV")
    (dv,) = [r for r in report.results if r.check == "health-frozen" and r.tag == "FI-102.PV"]
    assert dv.status is Status.WARN
    assert failed(report, "health-status", "AIC-103.PV")
    statuses = [r.tag for r in report.results if r.check == "health-status"]
    assert len(statuses) == len(set(statuses))  # one line per tag, not two
    assert not report.go


async def test_a_cv_without_room_for_its_predicted_excursion_is_no_go(heater: SimServer) -> None:
    """Open-loop plan, TIC-101.PV limits 340 .. 362 around 350: it has 11 of room less
    the margin, the prior predicts 2 °C/% × 4 % = 8: GO; with a ±6 % signal (12): NO-GO."""
    heater.plant.set_mode_as_operator("TIC-101", Mode.MAN)
    await heater.advance(1200.0)
    plan = plan_for("heater_tic101_open_loop", heater)
    data = plan.model_dump(mode="json")
    data["cvs"][0].update(low=340.0, high=362.0)
    data["checks"]["cv_margin_fraction"] = 0.01
    report = await gate(parse_plan(data, "p"))
    (room,) = [r for r in report.results if r.check == "room-to-move" and r.tag == "TIC-101.PV"]
    assert room.status is Status.PASS, room.message
    assert room.threshold == pytest.approx(8.0)
    data["mvs"][0]["signal"]["amplitude"] = 6.0
    data["mvs"][0]["max_move"] = 12.0
    report = await gate(parse_plan(data, "p"))
    assert failed(report, "room-to-move", "TIC-101.PV")


@pytest.mark.parametrize(("tag", "period_s"), [("FIC-401", 135.0), ("TIC-501", 143.0)])
async def test_problem_loops_fail_oscillation_with_the_right_period(
    tag: str, period_s: float
) -> None:
    """The sticky and the over-tuned loops fail oscillation, period within 10 %."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "problem_loops.yaml"))
    plant.advance(3 * 3600.0)  # the sticky valve settles into its limit cycle in ~2 h
    srv = SimServer(plant, port=free_port(), lockstep=True, allow_insecure=True)
    data = {
        "name": f"{tag} closed loop",
        "server": {"endpoint": srv.endpoint, "policy": "None", "mode": "None", "username": None},
        "mvs": [
            {
                "tag": tag,
                "write": "SP",
                "mode": "AUTO",
                "low": 0.0,
                "high": 300.0,
                "max_move": 5.0,
                "min_hold_s": 60.0,
                "signal": {"kind": "steps", "amplitude": 1.0},
            }
        ],
        "scan_s": 1.0,
        "max_duration_s": 7200.0,
        "checks": {"window_s": 1800.0},
    }
    async with asyncio.timeout(TIMEOUT), srv:
        report = await gate(parse_plan(data, "p"))
    messages = failed(report, "oscillation", f"{tag}.PV")
    assert messages
    period = float(messages[0].split("period ")[1].split(" s")[0])
    assert period == pytest.approx(period_s, rel=0.10)


async def test_check_command_says_go(
    heater: SimServer,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """`stepagent check PLAN --json` prints the verdict and exits 0 on GO."""
    monkeypatch.setenv("STEPAGENT_DATA_DIR", str(tmp_path / "data"))
    plan = plan_for("heater_tic101_closed_loop", heater)
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(plan.model_dump(mode="json")))
    code = await asyncio.wait_for(asyncio.to_thread(main, ["check", str(path), "--json"]), TIMEOUT)
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["verdict"] == "GO"


# ------------------------------------------------------------------- the read side


@pytest_asyncio.fixture
async def secure(tmp_path: Path) -> AsyncIterator[SimServer]:
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    srv = SimServer(
        plant,
        port=free_port(),
        lockstep=True,
        users={"agent": SecretStr("agent-pass-1234")},
        pki_dir=tmp_path / "server-pki",
    )
    async for s in serving(srv):
        yield s


def secure_client(srv: SimServer, pki: Path, password: str, tofu: bool) -> DcsClient:
    return DcsClient(
        srv.endpoint,
        "urn:stepagent:sim",
        username="agent",
        password=SecretStr(password),
        pki_dir=pki,
        trust_on_first_use=tofu,
    )


async def test_secure_read_side_trusts_on_first_use_then_by_list(
    secure: SimServer, tmp_path: Path
) -> None:
    """TOFU stores the server certificate; later connections need it on the trust list."""
    pki = tmp_path / "agent-pki"
    with pytest.raises(TransportError, match="not trusted"):
        await asyncio.wait_for(
            secure_client(secure, pki, "agent-pass-1234", False).connect(), TIMEOUT
        )
    async with asyncio.timeout(TIMEOUT), secure_client(secure, pki, "agent-pass-1234", True) as c:
        readings = await c.read(["TIC-101.PV", "TIC-101.MODE", "XX-1.PV"])
        meta = await c.meta("TIC-101.PV")
    assert list((pki / "trusted").glob("*.der"))
    assert readings["TIC-101.PV"].good
    assert readings["TIC-101.PV"].value == pytest.approx(350.0, abs=2.0)
    assert readings["TIC-101.MODE"].value == 1.0
    assert not readings["XX-1.PV"].good
    assert readings["XX-1.PV"].status == "BadNodeIdUnknown"
    assert meta.eu_range == (250.0, 450.0)
    async with asyncio.timeout(TIMEOUT), secure_client(secure, pki, "agent-pass-1234", False) as c:
        assert (await c.read(["FI-102.PV"]))["FI-102.PV"].good


async def test_wrong_password_and_absent_server_are_one_clear_error(
    secure: SimServer, tmp_path: Path
) -> None:
    """A wrong password and a server that is not there each raise TransportError."""
    with pytest.raises(TransportError, match="wrong user or password"):
        await asyncio.wait_for(secure_client(secure, tmp_path, "nope", True).connect(), TIMEOUT)
    absent = DcsClient(
        f"opc.tcp://127.0.0.1:{free_port()}/x",
        "urn:stepagent:sim",
        policy="None",
        mode="None",
        timeout_s=2.0,
    )
    with pytest.raises(TransportError, match="cannot connect"):
        await asyncio.wait_for(absent.connect(), TIMEOUT)


async def test_reconnect_after_the_server_restarts(tmp_path: Path) -> None:
    """The read side notices the loss and reconnects with backoff (no real waiting)."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    port = free_port()
    srv = SimServer(plant, port=port, lockstep=True, allow_insecure=True)
    await asyncio.wait_for(srv.start(), TIMEOUT)
    client = DcsClient(srv.endpoint, "urn:stepagent:sim", policy="None", mode="None", timeout_s=2.0)
    await asyncio.wait_for(client.connect(), TIMEOUT)
    await asyncio.wait_for(srv.stop(), TIMEOUT)
    with pytest.raises(TransportError):
        await asyncio.wait_for(client.read(["TIC-101.PV"]), TIMEOUT)
    srv2 = SimServer(plant, port=port, lockstep=True, allow_insecure=True)
    delays: list[float] = []

    async def no_wait(dt: float) -> None:
        delays.append(dt)
        if len(delays) == 1:
            await srv2.start()

    await asyncio.wait_for(client.reconnect(attempts=4, first_delay_s=0.5, sleep=no_wait), TIMEOUT)
    try:
        assert (await asyncio.wait_for(client.read(["TIC-101.PV"]), TIMEOUT))["TIC-101.PV"].good
        assert delays[0] == 0.5
    finally:
        await asyncio.wait_for(client.close(), TIMEOUT)
        await asyncio.wait_for(srv2.stop(), TIMEOUT)


async def test_reads_are_batched_within_the_servers_limit(heater: SimServer) -> None:
    """With MaxNodesPerRead 5, 22 tags are read in five requests, in order, with status."""
    client = DcsClient(heater.endpoint, "urn:stepagent:sim", policy="None", mode="None")
    tags = list(heater.plant.tags)
    async with asyncio.timeout(TIMEOUT), client:
        client._max_read = 5  # as a server announcing OperationLimits.MaxNodesPerRead = 5
        readings = await client.read(tags)
        history = await client.history("FI-102.PV", heater.plant.start, heater.plant.now)
        info = await client.compression("FI-102.PV")
    assert list(readings) == tags
    assert all(r.good for r in readings.values())
    assert readings["TIC-101.KC"].value == pytest.approx(0.35)
    assert len(history) == 1801
    assert info.compressing is False
    assert info.exception_deviation == 0.0


async def test_guard_and_gateway_write_to_the_simulated_plant(
    heater: SimServer, tmp_path: Path
) -> None:
    """Through the guard: a write in MAN reads back; the operator's change stops the next."""
    from agent.dcs.gateway import WriteGateway
    from agent.errors import OperatorTookOverError, PlantRejectedError
    from agent.run import Guard, Journal

    await heater.operator_write("TIC-101.MODE", float(Mode.MAN))
    plan = plan_for("heater_tic101_open_loop", heater)
    client = DcsClient(heater.endpoint, "urn:stepagent:sim", policy="None", mode="None")
    async with asyncio.timeout(TIMEOUT), client:
        gateway = WriteGateway(client)
        guard = Guard(plan, gateway, Journal(tmp_path / "journal.jsonl"))
        assert await guard.start() == {"TIC-101.OP": pytest.approx(50.0, abs=1.0)}
        record = await guard.write("TIC-101.OP", 54.0)
        assert record.read_back == 54.0
        assert heater.plant.value("TIC-101.OP") == 54.0
        await heater.operator_write("TIC-101.OP", 47.0)  # the operator moves the MV
        with pytest.raises(OperatorTookOverError):
            await guard.write("TIC-101.OP", 50.0)
        assert heater.plant.value("TIC-101.OP") == 47.0
        await heater.operator_write("TIC-101.MODE", float(Mode.AUTO))
        with pytest.raises(PlantRejectedError, match="BadNotWritable"):
            await gateway.write("TIC-101.OP", 50.0)  # the plant refuses an OP in AUTO


async def test_the_tested_loop_mode_is_checked_even_when_not_listed(heater: SimServer) -> None:
    """An open-loop MV needs its loop in MAN, whether or not required_modes names it."""
    report = await gate(plan_for("heater_tic101_open_loop", heater, required_modes={}))
    assert failed(report, "mode", "TIC-101") == ["TIC-101 is in AUTO; the plan needs MAN"]


async def test_a_fresh_plant_is_wait_with_its_skipped_checks_listed() -> None:
    """A plant with seconds of history: the history checks are listed as SKIP, each with
    its sample count, and the verdict is WAIT, not GO (nothing failed: a run may go on)."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    plant.advance(5.0)
    srv = SimServer(plant, port=free_port(), lockstep=True, allow_insecure=True)
    async for s in serving(srv):
        report = await gate(plan_for("heater_tic101_closed_loop", s))
    skipped = {(r.check, r.tag) for r in report.results if r.status is Status.SKIP}
    assert {
        ("health-frozen", "TIC-101.PV"),
        ("oscillation", "TIC-101.PV"),
        ("steady-state", "TIC-101.PV"),
    } <= skipped, report.table()
    assert report.go
    assert report.verdict == "WAIT"
    assert report.to_dict()["verdict"] == "WAIT"
    assert "too little history" in report.table()
    assert report.table().startswith(f"{report.plan}: WAIT")


async def test_a_node_the_server_does_not_have_is_named(heater: SimServer) -> None:
    """A plan of another plant (TIC-601) against the heater, and the heater's plan with
    one DV the heater does not have: the gate names the missing nodes in plain words,
    not as a want of source timestamps."""
    with pytest.raises(
        UnknownNodeError, match=r"^nodes TIC-601\.PV, .* do not exist on this server"
    ):
        await gate(plan_for("pure_deadtime_open_loop", heater))
    with pytest.raises(UnknownNodeError) as caught:
        await gate(plan_for("heater_tic101_open_loop", heater, dvs=["FI-102.PV", "FI-999.PV"]))
    assert str(caught.value).startswith("node FI-999.PV does not exist on this server")
    assert caught.value.nodes == ("FI-999.PV",)
