"""Sessions that end as a server's should: one closed (by the client, or idle past its
timeout, which may be as short as :data:`MIN_SESSION_TIMEOUT_S`) refuses whatever still
arrives on it with ``BadSessionClosed``; a write the network held back does not land
after its session has gone (asyncua's own server would still apply it)."""

from __future__ import annotations

from typing import Any

from asyncua import ua
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.server.internal_session import InternalSession, SessionState

__all__ = ["MIN_SESSION_TIMEOUT_S", "ClosingSession", "install_sessions"]

_ANONYMOUS = User(role=UserRole.Anonymous)
#: The shortest session timeout the simulated server grants, s (asyncua's: 5 s).
MIN_SESSION_TIMEOUT_S = 1.0


class ClosingSession(InternalSession):  # type: ignore[misc]  # asyncua is Any to mypy
    """A session that refuses every service once it is closed."""

    def _open(self) -> None:
        if self.state is SessionState.Closed:
            raise ua.uaerrors.BadSessionClosed()

    async def read(self, params: Any) -> Any:
        self._open()
        return await super().read(params)

    async def write(self, params: Any) -> Any:
        self._open()
        return await super().write(params)

    async def history_read(self, params: Any) -> Any:
        self._open()
        return await super().history_read(params)

    async def call(self, params: Any) -> Any:
        self._open()
        return await super().call(params)

    async def browse(self, params: Any) -> Any:
        self._open()
        return await super().browse(params)

    async def translate_browsepaths_to_nodeids(self, params: Any) -> Any:
        self._open()
        return await super().translate_browsepaths_to_nodeids(params)


def install_sessions(iserver: Any) -> None:
    """Have asyncua's internal server grant session timeouts down to
    :data:`MIN_SESSION_TIMEOUT_S` and make its sessions :class:`ClosingSession`."""
    iserver.min_session_timeout_ms = MIN_SESSION_TIMEOUT_S * 1000.0

    def create_session(name: str, user: Any = _ANONYMOUS, external: bool = False) -> Any:
        return ClosingSession(
            iserver,
            iserver.aspace,
            iserver.subscription_service,
            name,
            user=user,
            external=external,
        )

    iserver.create_session = create_session
