"""The simulated DCS's APC watchdog: a stale counter sheds the agent and returns the loops."""

from __future__ import annotations

import asyncio

import pytest
from asyncua import Client, ua

from agent.sim import Mode, Plant, PlantFile, SimServer, WriteOutcome
from agent.sim.watchdog import WatchdogState

from ..conftest import free_port


def armed_heater(spec: PlantFile) -> Plant:
    plant = Plant(spec)
    plant.write("TIC-101.MODE", float(Mode.MAN))
    plant.advance(10.0)
    assert plant.write("WATCHDOG.COUNT", 1.0) is WriteOutcome.OK  # armed: snapshot taken
    return plant


def test_a_stale_watchdog_returns_the_loops(heater_spec: PlantFile) -> None:
    """The agent moves the OP and then stops refreshing: after the timeout the OP is back."""
    plant = armed_heater(heater_spec)
    op0 = plant.value("TIC-101.OP")
    plant.write("TIC-101.OP", op0 + 5.0)
    plant.advance(59.0)
    assert plant.value("TIC-101.OP") == pytest.approx(op0 + 5.0)
    plant.advance(2.0)
    assert plant.value("TIC-101.OP") == pytest.approx(op0)
    assert plant.value("TIC-101.MODE") == float(Mode.MAN)
    assert plant.value("WATCHDOG.STATE") == float(WatchdogState.TRIPPED)


def test_refreshing_keeps_it_armed_and_zero_disarms(heater_spec: PlantFile) -> None:
    """A changing counter keeps the test alive; 0 ends it cleanly (no return by the DCS)."""
    plant = armed_heater(heater_spec)
    plant.write("TIC-101.OP", 53.0)
    for k in range(2, 8):
        plant.advance(30.0)
        plant.write("WATCHDOG.COUNT", float(k))
    assert plant.value("TIC-101.OP") == pytest.approx(53.0)
    assert plant.value("WATCHDOG.STATE") == float(WatchdogState.ARMED)
    plant.write("WATCHDOG.COUNT", 0.0)
    plant.advance(300.0)
    assert plant.value("TIC-101.OP") == pytest.approx(53.0)
    assert plant.value("WATCHDOG.STATE") == float(WatchdogState.IDLE)


def test_the_operators_mode_is_restored_too(heater_spec: PlantFile) -> None:
    """A loop put in AUTO by the test returns to MAN and its held OP."""
    plant = armed_heater(heater_spec)
    op0 = plant.value("TIC-101.OP")
    plant.write("TIC-101.MODE", float(Mode.AUTO))
    plant.advance(120.0)
    assert plant.value("TIC-101.MODE") == float(Mode.MAN)
    assert plant.value("TIC-101.OP") == pytest.approx(op0)


@pytest.mark.asyncio
@pytest.mark.integration
async def test_watchdog_over_opc_ua(heater_spec: PlantFile) -> None:
    """WATCHDOG.COUNT is an Int32 the agent writes; STATE shows armed, then tripped."""
    srv = SimServer(Plant(heater_spec), port=free_port(), lockstep=True, allow_insecure=True)
    async with asyncio.timeout(60.0), srv, Client(srv.endpoint, timeout=10) as c:
        ns = await c.get_namespace_index("urn:stepagent:sim")
        count = c.get_node(ua.NodeId("WATCHDOG.COUNT", ns))
        state = c.get_node(ua.NodeId("WATCHDOG.STATE", ns))
        await count.write_value(ua.DataValue(ua.Variant(7, ua.VariantType.Int32)))
        assert await state.read_value() == int(WatchdogState.ARMED)
        await srv.advance(61.0)
        assert await state.read_value() == int(WatchdogState.TRIPPED)
        with pytest.raises(ua.uaerrors.BadNotWritable):
            await state.write_value(ua.DataValue(ua.Variant(0, ua.VariantType.Int32)))
