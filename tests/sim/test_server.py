"""Integration: the simulated plant over real OPC UA, in lockstep, on a loopback port."""

from __future__ import annotations

import asyncio
import itertools
import math
import sys
from collections.abc import AsyncIterator
from datetime import timedelta
from pathlib import Path

import pytest
import pytest_asyncio
from asyncua import Client, ua
from asyncua.crypto.cert_gen import setup_self_signed_certificate
from asyncua.ua import uaerrors
from cryptography.x509.oid import ExtendedKeyUsageOID
from pydantic import SecretStr

from agent.sim import NAMESPACE_URI, Plant, PlantFile, SimServer

from ..conftest import free_port, serving

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]

TIMEOUT = 30.0  # s, for any single await against the server
ADVANCE_CHUNK_S = 1200.0  # plant s per Advance call


@pytest_asyncio.fixture
async def server(heater_spec: PlantFile) -> AsyncIterator[SimServer]:
    """The fired heater in lockstep, insecure endpoint allowed, on a free loopback port."""
    srv = SimServer(Plant(heater_spec), port=free_port(), lockstep=True, allow_insecure=True)
    async for s in serving(srv):
        yield s


@pytest_asyncio.fixture
async def client(server: SimServer) -> AsyncIterator[Client]:
    """An anonymous client on the None endpoint."""
    c = Client(server.endpoint, timeout=10)
    async with asyncio.timeout(TIMEOUT):
        await c.connect()
    try:
        yield c
    finally:
        async with asyncio.timeout(TIMEOUT):
            await c.disconnect()


class Plantside:
    """Small helpers a test uses to talk to the server."""

    def __init__(self, client: Client, ns: int) -> None:
        self.c, self.ns = client, ns

    def node(self, name: str) -> object:
        return self.c.get_node(ua.NodeId(name, self.ns))

    async def read(self, name: str) -> ua.DataValue:
        async with asyncio.timeout(TIMEOUT):
            return await self.c.get_node(ua.NodeId(name, self.ns)).read_data_value(
                raise_on_bad_status=False
            )

    async def value(self, name: str) -> float:
        dv = await self.read(name)
        return float(dv.Value.Value)

    async def write(self, name: str, value: float | int, vtype: ua.VariantType) -> None:
        async with asyncio.timeout(TIMEOUT):
            await self.c.get_node(ua.NodeId(name, self.ns)).write_value(
                ua.DataValue(ua.Variant(value, vtype))
            )

    async def call(self, method: str, *args: ua.Variant) -> object:
        sim = self.c.get_node(ua.NodeId("Simulation", self.ns))
        async with asyncio.timeout(TIMEOUT):
            return await sim.call_method(ua.NodeId(f"Simulation.{method}", self.ns), *args)

    async def advance(self, seconds: float) -> float:
        """Advance the plant, in calls of at most ``ADVANCE_CHUNK_S`` (a long one would
        take seconds of CPU inside one request, and a busy machine could time it out)."""
        t = math.nan
        while seconds > 0:
            step = min(seconds, ADVANCE_CHUNK_S)
            got = await self.call("Advance", ua.Variant(step, ua.VariantType.Double))
            assert isinstance(got, float)
            t, seconds = got, seconds - step
        return t


@pytest_asyncio.fixture
async def plant(client: Client) -> Plantside:
    async with asyncio.timeout(TIMEOUT):
        ns = await client.get_namespace_index(NAMESPACE_URI)
    return Plantside(client, ns)


D = ua.VariantType.Double
I32 = ua.VariantType.Int32


async def test_browse_shows_loops_and_analog_items(client: Client, plant: Plantside) -> None:
    """Objects hold a node per tag; PV is an AnalogItem with EURange and units."""
    async with asyncio.timeout(TIMEOUT):
        names = {
            (await n.read_browse_name()).Name for n in await client.nodes.objects.get_children()
        }
        assert {"TIC-101", "FIC-101", "AIC-103", "FI-102", "Simulation"} <= names
        tic = client.get_node(ua.NodeId("TIC-101", plant.ns))
        params = {(await n.read_browse_name()).Name for n in await tic.get_children()}
        assert params == {"PV", "SP", "OP", "MODE", "KC", "TI", "TD"}
        pv = client.get_node(ua.NodeId("TIC-101.PV", plant.ns))
        assert await pv.read_type_definition() == ua.NodeId(ua.ObjectIds.AnalogItemType)
        assert await pv.read_data_type() == ua.NodeId(ua.ObjectIds.Double)
        rng = await (await pv.get_child(["0:EURange"])).read_value()
        assert (rng.Low, rng.High) == (250.0, 450.0)
        eu = await (await pv.get_child(["0:EngineeringUnits"])).read_value()
        assert eu.DisplayName.Text == "°C"
        assert eu.UnitId == 4408652  # UNECE "CEL"
        mode = client.get_node(ua.NodeId("TIC-101.MODE", plant.ns))
        enum = await (await mode.get_child(["0:EnumStrings"])).read_value()
        assert [e.Text for e in enum] == ["MAN", "AUTO", "CAS"]
    dv = await plant.read("TIC-101.MODE")
    assert dv.Value.VariantType == I32
    assert dv.Value.Value == 1


async def test_op_write_in_man_moves_pv_after_the_deadtime(
    plant: Plantside, server: SimServer
) -> None:
    """TIC-101 in MAN: the OP write reads back, and the PV moves only after ~267 s."""
    await plant.write("TIC-101.MODE", 0, I32)
    await plant.advance(60.0)
    pv0 = await plant.value("TIC-101.PV")
    await plant.write("TIC-101.OP", 55.0, D)
    assert await plant.value("TIC-101.OP") == 55.0
    await plant.advance(250.0)
    assert abs(await plant.value("TIC-101.PV") - pv0) < 1.5  # noise only (sd 0.25)
    await plant.advance(900.0)
    # 1.6 degC/% with AIC-103 in AUTO, as the plant file's true model says.
    assert await plant.value("TIC-101.PV") - pv0 == pytest.approx(8.0, abs=1.5)


async def test_writes_the_mode_forbids_are_rejected(plant: Plantside) -> None:
    """OP in AUTO and SP in MAN or CAS answer BadNotWritable; the value is unchanged."""
    op = await plant.value("TIC-101.OP")
    with pytest.raises(uaerrors.BadNotWritable):
        await plant.write("TIC-101.OP", 60.0, D)
    assert await plant.value("TIC-101.OP") == op
    with pytest.raises(uaerrors.BadNotWritable):
        await plant.write("FIC-101.SP", 5.5, D)
    await plant.write("TIC-101.MODE", 0, I32)
    with pytest.raises(uaerrors.BadNotWritable):
        await plant.write("TIC-101.SP", 360.0, D)
    with pytest.raises(uaerrors.BadOutOfRange):
        await plant.write("TIC-101.OP", 101.0, D)
    with pytest.raises(uaerrors.BadNotWritable):
        await plant.write("TIC-101.PV", 300.0, D)


async def test_wrong_variant_type_is_bad_type_mismatch(plant: Plantside) -> None:
    """Float or Int32 to a Double and Double to the Int32 MODE are BadTypeMismatch."""
    await plant.write("TIC-101.MODE", 0, I32)
    with pytest.raises(uaerrors.BadTypeMismatch):
        await plant.write("TIC-101.OP", 55.0, ua.VariantType.Float)
    with pytest.raises(uaerrors.BadTypeMismatch):
        await plant.write("TIC-101.OP", 55, I32)
    with pytest.raises(uaerrors.BadTypeMismatch):
        await plant.write("TIC-101.MODE", 1.0, D)
    assert await plant.value("TIC-101.MODE") == 0


async def test_history_has_every_scan_when_compression_is_off(heater_spec: PlantFile) -> None:
    """HistoryRead returns one value per scan, in order, with simulation timestamps, over
    several responses (a server paging at 1,000 values: continuation points followed).
    One 10,000-value response took longer than the client's 10 s timeout on a loaded CI
    machine; 1,000 at a time do not."""
    srv = SimServer(
        Plant(heater_spec), port=free_port(), lockstep=True, allow_insecure=True,
        history_page=1_000,
    )  # fmt: skip
    async for server in serving(srv):
        async with asyncio.timeout(TIMEOUT), Client(server.endpoint, timeout=10) as client:
            plant = Plantside(client, await client.get_namespace_index(NAMESPACE_URI))
            await _every_scan(client, plant, server)


async def _every_scan(client: Client, plant: Plantside, server: SimServer) -> None:
    await plant.advance(3_000.0)
    start = server.plant.start
    node = client.get_node(ua.NodeId("TIC-101.PV", plant.ns))
    async with asyncio.timeout(TIMEOUT):
        history = await node.read_raw_history(start, start + timedelta(seconds=3_000))
        compressing = await (await node.get_child([f"{plant.ns}:Compressing"])).read_value()
        ha = await node.get_child(["0:HA Configuration"])
        exc = await (await ha.get_child(["0:ExceptionDeviation"])).read_value()
        stepped = await (await ha.get_child(["0:Stepped"])).read_value()
        refs = await node.get_references(refs=ua.ObjectIds.HasHistoricalConfiguration)
    assert compressing is False
    assert exc == 0.0
    assert stepped is False
    assert [r.BrowseName.Name for r in refs] == ["HA Configuration"]
    assert len(history) == 3_001  # four responses: continuation points work
    stamps = [dv.SourceTimestamp for dv in history]
    assert stamps[0] == start
    assert all(b - a == timedelta(seconds=1) for a, b in itertools.pairwise(stamps))


async def test_history_is_compressed_when_compression_is_on(
    client: Client, plant: Plantside, server: SimServer
) -> None:
    """After SetCompression the archive holds far fewer points and says so."""
    await plant.call(
        "SetCompression",
        ua.Variant("TIC-101.PV", ua.VariantType.String),
        ua.Variant(True, ua.VariantType.Boolean),
        ua.Variant(1.0, D),
        ua.Variant(0.5, D),
    )
    await plant.advance(3600.0)
    start = server.plant.start
    node = client.get_node(ua.NodeId("TIC-101.PV", plant.ns))
    async with asyncio.timeout(TIMEOUT):
        history = await node.read_raw_history(start, start + timedelta(hours=1))
        compressing = await (await node.get_child([f"{plant.ns}:Compressing"])).read_value()
        compdev = await (await node.get_child([f"{plant.ns}:CompDev"])).read_value()
        ha = await node.get_child(["0:HA Configuration"])
        exc = await (await ha.get_child(["0:ExceptionDeviation"])).read_value()
    assert (compressing, compdev, exc) == (True, 1.0, 0.5)
    assert 1 < len(history) < 3601 / 10


async def test_scenario_methods(plant: Plantside) -> None:
    """Disturbance, bad status, freeze, operator mode change and write, as tests need."""
    s = ua.VariantType.String
    new = await plant.call("InjectDisturbance", ua.Variant("feed_flow", s), ua.Variant(5.0, D))
    assert new == 125.0
    await plant.call(
        "SetStatus", ua.Variant("FI-102.PV", s), ua.Variant(False, ua.VariantType.Boolean)
    )
    dv = await plant.read("FI-102.PV")
    assert dv.StatusCode.value == ua.StatusCodes.BadSensorFailure
    await plant.call(
        "SetStatus", ua.Variant("FI-102.PV", s), ua.Variant(True, ua.VariantType.Boolean)
    )
    await plant.call(
        "Freeze", ua.Variant("TIC-101.PV", s), ua.Variant(True, ua.VariantType.Boolean)
    )
    held = await plant.value("TIC-101.PV")
    await plant.advance(30.0)
    assert await plant.value("TIC-101.PV") == held
    await plant.call("SetMode", ua.Variant("AIC-103", s), ua.Variant(0, I32))
    assert await plant.value("AIC-103.MODE") == 0
    await plant.call("OperatorWrite", ua.Variant("AIC-103.OP", s), ua.Variant(42.0, D))
    assert await plant.value("AIC-103.OP") == 42.0
    with pytest.raises(uaerrors.BadInvalidArgument):
        await plant.call("InjectDisturbance", ua.Variant("nothing", s), ua.Variant(5.0, D))
    with pytest.raises(uaerrors.BadTypeMismatch):
        await plant.call("Advance", ua.Variant(5, I32))
    with pytest.raises(uaerrors.BadNotWritable):
        await plant.call("OperatorWrite", ua.Variant("TIC-101.OP", s), ua.Variant(42.0, D))


async def test_simtime_follows_advance(plant: Plantside, server: SimServer) -> None:
    """Advance returns the new plant time and SimTime shows it as a UTC timestamp."""
    assert await plant.advance(90.0) == 90.0
    dv = await plant.read("Simulation.SimTime")
    assert dv.Value.Value == server.plant.start + timedelta(seconds=90)
    assert (await plant.read("TIC-101.PV")).SourceTimestamp == server.plant.start + timedelta(
        seconds=90
    )


async def test_held_values_keep_the_stamp_of_their_last_change(
    plant: Plantside, server: SimServer
) -> None:
    """Measurements are stamped every step; an output in MAN and a mode keep
    the source timestamp of their last change (OPC UA Part 4, 7.7.3) until they change."""
    start = server.plant.start
    await plant.write("TIC-101.MODE", 0, I32)  # MAN, at plant time 0
    await plant.advance(60.0)
    await plant.write("TIC-101.OP", 53.0, D)  # at 60 s
    await plant.advance(30.0)
    stamp = {t: (await plant.read(f"TIC-101.{t}")).SourceTimestamp for t in ("PV", "OP", "MODE")}
    assert stamp["PV"] == start + timedelta(seconds=90)
    assert stamp["OP"] == start + timedelta(seconds=60)
    assert stamp["MODE"] == start


async def test_a_restamping_dcs_stamps_every_node_every_step(heater_spec: PlantFile) -> None:
    """``restamp_held``: every node, held values too, carries the time of the last step."""
    srv = SimServer(
        Plant(heater_spec), port=free_port(), lockstep=True, allow_insecure=True, restamp_held=True
    )
    async with asyncio.timeout(TIMEOUT), srv, Client(srv.endpoint, timeout=10) as c:
        p = Plantside(c, await c.get_namespace_index(NAMESPACE_URI))
        await p.advance(90.0)
        for tag in ("TIC-101.PV", "TIC-101.SP", "TIC-101.MODE"):
            assert (await p.read(tag)).SourceTimestamp == srv.plant.start + timedelta(seconds=90)


async def run_script(heater_spec: PlantFile) -> list[float]:
    """One scripted session: mode change, OP move, disturbance; returns TIC-101 history."""
    srv = SimServer(Plant(heater_spec), port=free_port(), lockstep=True, allow_insecure=True)
    async with asyncio.timeout(TIMEOUT), srv, Client(srv.endpoint, timeout=10) as c:
        p = Plantside(c, await c.get_namespace_index(NAMESPACE_URI))
        await p.write("TIC-101.MODE", 0, I32)
        await p.advance(120.0)
        await p.write("TIC-101.OP", 53.0, D)
        await p.advance(300.0)
        await p.call(
            "InjectDisturbance", ua.Variant("feed_flow", ua.VariantType.String), ua.Variant(-8.0, D)
        )
        await p.advance(600.0)
        node = c.get_node(ua.NodeId("TIC-101.PV", p.ns))
        start = srv.plant.start
        history = await node.read_raw_history(start, start + timedelta(seconds=1020))
    return [float(dv.Value.Value) for dv in history]


async def test_two_lockstep_runs_give_identical_data(heater_spec: PlantFile) -> None:
    """Same plant file, same client actions: bit-identical history."""
    a = await run_script(heater_spec)
    b = await run_script(heater_spec)
    assert len(a) == 1021
    assert a == b


async def test_asyncua_command_line_tools_work(server: SimServer, plant: Plantside) -> None:
    """uals lists the plant's objects and uaread reads a PV."""
    bindir = Path(sys.executable).parent

    async def tool(*args: str) -> str:
        proc = await asyncio.create_subprocess_exec(
            *args, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
        )
        async with asyncio.timeout(TIMEOUT):
            out, err = await proc.communicate()
        assert proc.returncode == 0, (out + err).decode()  # a timeout is told on stdout
        return out.decode()

    # The tools' socket timeout is 1 s by default: too short on a loaded CI machine.
    wait = ("--timeout", str(int(TIMEOUT)))
    listing = await tool(str(bindir / "uals"), *wait, "-u", server.endpoint, "-n", "i=85")
    assert "TIC-101" in listing
    value = await tool(
        str(bindir / "uaread"), *wait, "-u", server.endpoint, "-n", f"ns={plant.ns};s=TIC-101.PV"
    )
    assert float(value.strip()) == pytest.approx(350.0, abs=2.0)


# ------------------------------------------------------------------------ security


@pytest.fixture(scope="module")
def client_pki(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A client certificate and key, made once for the module."""
    d = tmp_path_factory.mktemp("client-pki")
    cert, key = d / "client-cert.der", d / "client-key.pem"
    asyncio.run(
        setup_self_signed_certificate(
            key,
            cert,
            "urn:stepagent:test-client",
            "localhost",
            [ExtendedKeyUsageOID.CLIENT_AUTH],
            {"commonName": "stepagent test client"},
        )
    )
    return cert, key


@pytest_asyncio.fixture
async def secure_server(heater_spec: PlantFile, tmp_path: Path) -> AsyncIterator[SimServer]:
    """The default configuration: secure policies only, one user, anonymous refused."""
    srv = SimServer(
        Plant(heater_spec),
        port=free_port(),
        lockstep=True,
        users={"operator": SecretStr("s3cret-pass")},
        pki_dir=tmp_path / "pki",
    )
    async for s in serving(srv):
        yield s


async def secure_client(
    srv: SimServer, pki: tuple[Path, Path], policy: str, user: str | None, password: str | None
) -> Client:
    c = Client(srv.endpoint, timeout=10)
    c.application_uri = "urn:stepagent:test-client"
    await c.set_security_string(f"{policy},{pki[0]},{pki[1]}")
    if user is not None:
        c.set_user(user)
    if password is not None:
        c.set_password(password)
    return c


@pytest.mark.parametrize(
    "policy",
    ["Basic256Sha256,SignAndEncrypt", "Basic256Sha256,Sign", "Aes256Sha256RsaPss,SignAndEncrypt"],
)
async def test_secure_connection_with_user_and_password(
    secure_server: SimServer, client_pki: tuple[Path, Path], policy: str
) -> None:
    """Each secure policy works with the configured user, and reads a PV."""
    c = await secure_client(secure_server, client_pki, policy, "operator", "s3cret-pass")
    async with asyncio.timeout(TIMEOUT), c:
        ns = await c.get_namespace_index(NAMESPACE_URI)
        value = await c.get_node(ua.NodeId("TIC-101.PV", ns)).read_value()
    assert value == pytest.approx(350.0, abs=2.0)


async def test_anonymous_and_wrong_password_are_refused(
    secure_server: SimServer, client_pki: tuple[Path, Path]
) -> None:
    """No user, a wrong password, or no security at all: the session is refused."""
    anon = await secure_client(
        secure_server, client_pki, "Basic256Sha256,SignAndEncrypt", None, None
    )
    with pytest.raises(uaerrors.UaStatusCodeError):
        async with asyncio.timeout(TIMEOUT), anon:
            pass
    wrong = await secure_client(
        secure_server, client_pki, "Basic256Sha256,SignAndEncrypt", "operator", "guess"
    )
    with pytest.raises(uaerrors.BadUserAccessDenied):
        async with asyncio.timeout(TIMEOUT), wrong:
            pass
    plain = Client(secure_server.endpoint, timeout=10)
    with pytest.raises((uaerrors.UaError, ConnectionError, TimeoutError)):
        async with asyncio.timeout(TIMEOUT), plain:
            pass
    async with asyncio.timeout(TIMEOUT):
        endpoints = await Client(
            secure_server.endpoint, timeout=10
        ).connect_and_get_server_endpoints()
    offered = {(e.SecurityPolicyUri.rsplit("#", 1)[-1], e.SecurityMode.name) for e in endpoints}
    assert offered == {
        ("Basic256Sha256", "Sign"),
        ("Basic256Sha256", "SignAndEncrypt"),
        ("Aes256_Sha256_RsaPss", "Sign"),
        ("Aes256_Sha256_RsaPss", "SignAndEncrypt"),
    }
    tokens = {t.TokenType.name for e in endpoints for t in e.UserIdentityTokens}
    assert tokens == {"UserName"}


async def test_free_running_clock_follows_wall_time_times_speed(heater_spec: PlantFile) -> None:
    """At speed 60, ten 0.1 s ticks of a fake wall clock advance the plant by 60 s."""
    srv = SimServer(Plant(heater_spec), port=free_port(), speed=60.0, allow_insecure=True)
    wall = [0.0]
    ticks = 0
    done = asyncio.Event()

    async def fake_sleep(dt: float) -> None:
        nonlocal ticks
        if ticks == 10:
            done.set()
            await asyncio.Event().wait()  # park until cancelled
        wall[0] += dt
        ticks += 1

    async with asyncio.timeout(TIMEOUT), srv, Client(srv.endpoint, timeout=10) as c:
        async with asyncio.TaskGroup() as tg:
            runner = tg.create_task(srv.run_free(0.1, wall_clock=lambda: wall[0], sleep=fake_sleep))
            await done.wait()
            runner.cancel()
        assert srv.plant.t_s == pytest.approx(60.0)
        p = Plantside(c, await c.get_namespace_index(NAMESPACE_URI))
        with pytest.raises(uaerrors.BadInvalidState):
            await p.advance(5.0)
