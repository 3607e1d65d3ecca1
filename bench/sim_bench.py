"""Simulation speed: plant seconds per wall second, in-process and through OPC UA.

Run: ``python -m bench.sim_bench`` (prints a Markdown table; takes about a minute).

The OPC UA rows run a four-hour plant test the way the agent will: every scan (6 s) the
client calls ``Simulation.Advance(6)`` and reads every tag of the plant with its status
and source timestamp in one Read request. "secure" uses Basic256Sha256 SignAndEncrypt
with a username and password.
"""

from __future__ import annotations

import asyncio
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from asyncua import Client, ua
from asyncua.crypto.cert_gen import setup_self_signed_certificate
from cryptography.x509.oid import ExtendedKeyUsageOID
from pydantic import SecretStr

from agent.logs import configure_logging
from agent.sim import NAMESPACE_URI, Plant, SimServer, free_loopback_port, load_plant_file

HEATER = Path(__file__).resolve().parents[1] / "config" / "plants" / "fired_heater.yaml"
TEST_S = 4 * 3600.0
SCAN_S = 6.0


@dataclass(frozen=True)
class Row:
    """One line of the table."""

    how: str
    plant_s: float
    wall_s: float

    @property
    def speed(self) -> float:
        """Plant seconds per wall second."""
        return self.plant_s / self.wall_s


def in_process() -> Row:
    plant = Plant(load_plant_file(HEATER))
    t0 = time.perf_counter()
    plant.advance(TEST_S)
    return Row("in-process, dt 1 s", TEST_S, time.perf_counter() - t0)


async def through_opcua(secure: bool, pki: Path) -> Row:
    plant = Plant(load_plant_file(HEATER))
    users = {"bench": SecretStr("bench-password")}
    srv = SimServer(
        plant,
        port=free_loopback_port(),
        lockstep=True,
        allow_insecure=not secure,
        users=users,
        pki_dir=pki / "server",
    )
    async with srv:
        client = Client(srv.endpoint, timeout=10)
        if secure:
            cert, key = pki / "client-cert.der", pki / "client-key.pem"
            await setup_self_signed_certificate(
                key,
                cert,
                "urn:stepagent:bench",
                "localhost",
                [ExtendedKeyUsageOID.CLIENT_AUTH],
                {"commonName": "bench"},
            )
            client.application_uri = "urn:stepagent:bench"
            await client.set_security_string(f"Basic256Sha256,SignAndEncrypt,{cert},{key}")
            client.set_user("bench")
            client.set_password("bench-password")
        async with client:
            ns = await client.get_namespace_index(NAMESPACE_URI)
            sim = client.get_node(ua.NodeId("Simulation", ns))
            advance = ua.NodeId("Simulation.Advance", ns)
            params = ua.ReadParameters()
            for name in plant.tags:
                rv = ua.ReadValueId()
                rv.NodeId = ua.NodeId(name, ns)
                rv.AttributeId = ua.AttributeIds.Value
                params.NodesToRead.append(rv)
            scans = round(TEST_S / SCAN_S)
            t0 = time.perf_counter()
            for _ in range(scans):
                await sim.call_method(advance, ua.Variant(SCAN_S, ua.VariantType.Double))
                values = await client.uaclient.read(params)
                assert len(values) == len(plant.tags)
            wall = time.perf_counter() - t0
    how = "OPC UA lockstep, " + ("Basic256Sha256 SignAndEncrypt" if secure else "None")
    return Row(f"{how}, {len(plant.tags)} tags read per scan", TEST_S, wall)


async def main() -> None:
    configure_logging("console", "error")
    rows = [in_process()]
    with tempfile.TemporaryDirectory() as d:
        rows.append(await through_opcua(False, Path(d)))
        rows.append(await through_opcua(True, Path(d)))
    print("Fired heater, four-hour test, scan 6 s (2,400 Advance calls through OPC UA)\n")
    print("| how | plant time | wall time | plant s per wall s |")
    print("| --- | ---: | ---: | ---: |")
    for r in rows:
        print(f"| {r.how} | {r.plant_s / 3600:.0f} h | {r.wall_s:.2f} s | {r.speed:,.0f} |")


if __name__ == "__main__":
    asyncio.run(main())
