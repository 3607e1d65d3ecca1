"""Integration: trust on first use against the secure simulated server — the server's
certificate is trusted only once the login succeeded."""

from __future__ import annotations

import asyncio
import os
import stat
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
import pytest_asyncio
from pydantic import SecretStr

from agent.dcs.client import DcsClient
from agent.errors import TransportError
from agent.sim import NAMESPACE_URI, Plant, SimServer, load_plant_file

from ..conftest import free_port, serving

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]

TIMEOUT = 30.0  # s, for any single await against the server
PLANT = Path(__file__).resolve().parents[2] / "config" / "plants" / "fired_heater.yaml"
PASSWORD = "the-right-one-42"


@pytest_asyncio.fixture
async def secure(tmp_path: Path) -> AsyncIterator[SimServer]:
    """The default server: secure policies only, user ``operator``, anonymous refused."""
    srv = SimServer(
        Plant(load_plant_file(PLANT)),
        port=free_port(),
        lockstep=True,
        users={"operator": SecretStr(PASSWORD)},
        pki_dir=tmp_path / "server-pki",
    )
    async for s in serving(srv):
        yield s


def tofu_client(srv: SimServer, pki: Path, password: str) -> DcsClient:
    return DcsClient(
        srv.endpoint,
        NAMESPACE_URI,
        username="operator",
        password=SecretStr(password),
        pki_dir=pki,
        trust_on_first_use=True,
    )


async def test_a_refused_login_on_first_use_trusts_nothing(
    secure: SimServer, tmp_path: Path
) -> None:
    """A wrong password with trust on first use leaves the trusted folder empty."""
    pki = tmp_path / "agent-pki"
    with pytest.raises(TransportError, match="wrong user or password"):
        async with asyncio.timeout(TIMEOUT):
            await tofu_client(secure, pki, "guess").connect()
    assert not list((pki / "trusted").glob("*"))


async def test_a_login_on_first_use_trusts_the_server_certificate(
    secure: SimServer, tmp_path: Path
) -> None:
    """The right password stores exactly the server's certificate, and the key stays private."""
    pki = tmp_path / "agent-pki"
    async with asyncio.timeout(TIMEOUT), tofu_client(secure, pki, PASSWORD) as dcs:
        assert (await dcs.read(["TIC-101.PV"]))["TIC-101.PV"].good
    served = (tmp_path / "server-pki" / "server-cert.der").read_bytes()
    assert [p.read_bytes() for p in (pki / "trusted").glob("*.der")] == [served]
    assert stat.S_IMODE(os.stat(pki / "client-key.pem").st_mode) == 0o600
    assert stat.S_IMODE(os.stat(pki).st_mode) == 0o700
