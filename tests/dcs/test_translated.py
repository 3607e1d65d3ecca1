"""asyncua's failures as the project's: a refusal is the plant's word, a session gone is
a lost connection (reconnect), never a refusal that would give an MV up."""

from __future__ import annotations

import pytest
from asyncua.ua import uaerrors

from agent.dcs.client import SESSION_GONE, DcsClient
from agent.errors import PlantRejectedError, TransportError


def _client() -> DcsClient:
    return DcsClient("opc.tcp://127.0.0.1:4840", "urn:stepagent:sim")


@pytest.mark.parametrize("gone", SESSION_GONE, ids=lambda t: t.__name__)
def test_a_session_the_server_no_longer_knows_is_a_lost_connection(
    gone: type[uaerrors.UaStatusCodeError],
) -> None:
    """BadSessionIdInvalid and its kind: TransportError, the connection marked lost (the
    recorder then reconnects; a return walk reconnects and writes again)."""
    client = _client()
    expected = pytest.raises(TransportError, match=f"{gone.__name__}: the session is gone")
    with expected, client.translated("write", "TIC-101.OP"):
        raise gone()
    assert client.lost.is_set()


def test_a_bystanders_call_leaves_the_lost_mark_to_the_return() -> None:
    client = _client()
    with pytest.raises(TransportError), client.translated("read", marks_lost=False):
        raise uaerrors.BadSessionIdInvalid()
    assert not client.lost.is_set()


def test_a_busy_server_refuses_and_the_connection_stands() -> None:
    """A service fault the server answers with (busy, too many operations): the plant's
    refusal, naming the node, the status and the call; nothing is marked lost."""
    client = _client()
    with pytest.raises(PlantRejectedError) as caught, client.translated("read", "TIC-101.PV"):
        raise uaerrors.BadTooManyOperations()
    assert "TIC-101.PV" in str(caught.value)
    assert "BadTooManyOperations" in str(caught.value)
    assert not client.lost.is_set()
