"""A write answered with a service fault saying its session is gone (``BadSessionClosed``:
the server closed an idle session, or restarted): unconfirmed, and the connection marked
lost at once, as a read so answered marks it. Before, nothing marked it: the run's next
try went out on the session the server had closed, and only a read's refusal after it
started the reconnect."""

from __future__ import annotations

import asyncio

import pytest
from asyncua import ua
from asyncua.client.ua_client import UaClient

from agent.dcs.gateway import WriteGateway
from agent.errors import WriteUnconfirmedError

from ..conftest import SERVER_TIMEOUT
from ..run.harness import open_loop_plant, rig

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]


@pytest.mark.parametrize(
    ("fault", "lost"),
    [(ua.uaerrors.BadSessionClosed, True), (ua.uaerrors.BadTooManyOperations, False)],
)
async def test_a_write_answered_session_closed_marks_the_connection_lost(
    monkeypatch: pytest.MonkeyPatch, fault: type[ua.uaerrors.UaStatusCodeError], lost: bool
) -> None:
    """The OP's write answered ``fault`` as the request's service result: unconfirmed
    (it may have been applied) either way; ``lost`` only when the fault says the session
    is gone (a refusal of the request by a working session keeps it)."""

    async def refused(self: UaClient, params: ua.WriteParameters) -> list[ua.StatusCode]:
        del self, params
        raise fault()

    async with asyncio.timeout(SERVER_TIMEOUT), rig(open_loop_plant(600.0)) as r:
        gw = WriteGateway(r.dcs)
        before = await gw.current("TIC-101.OP")
        monkeypatch.setattr(UaClient, "write", refused)
        with pytest.raises(WriteUnconfirmedError, match=fault.__name__):
            await gw.write("TIC-101.OP", before + 1.0)
        assert r.dcs.lost.is_set() is lost
