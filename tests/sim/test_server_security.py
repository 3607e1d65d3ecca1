"""The None policy is served on loopback only, whoever builds the server."""

from __future__ import annotations

import pytest

from agent.errors import SimulationError
from agent.sim import Plant, PlantFile, SimServer
from agent.sim.security import is_loopback


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1", True),
        ("127.8.9.10", True),
        ("::1", True),
        ("localhost", True),
        ("LocalHost", True),
        ("0.0.0.0", False),
        ("::", False),
        ("10.0.0.5", False),
        ("128.0.0.1", False),
        ("plant-gw.example.com", False),
        ("", False),
    ],
)
def test_loopback_is_127_slash_8_ipv6_one_and_localhost(host: str, loopback: bool) -> None:
    """Only 127.0.0.0/8, ::1 and the name localhost count as loopback."""
    assert is_loopback(host) is loopback


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20", "plant-gw.example.com"])
def test_an_insecure_server_beyond_loopback_is_refused(heater_spec: PlantFile, host: str) -> None:
    """SimServer with allow_insecure on a non-loopback host raises SimulationError naming it."""
    with pytest.raises(SimulationError, match="loopback only") as info:
        SimServer(Plant(heater_spec), host=host, allow_insecure=True)
    assert repr(host) in str(info.value)


@pytest.mark.parametrize("host", ["127.0.0.1", "::1", "localhost"])
def test_an_insecure_server_on_loopback_is_built(heater_spec: PlantFile, host: str) -> None:
    """allow_insecure on a loopback host is accepted."""
    assert SimServer(Plant(heater_spec), host=host, allow_insecure=True).allow_insecure
