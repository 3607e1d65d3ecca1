"""The client's side of a secure channel (:class:`ClientSecurity`): its certificate, the
server's endpoint for the plan's policy and mode, and the server's certificate checked
against the trust list (or trusted on first use, and stored once the login succeeded).

Basic256Sha256 or Aes256Sha256RsaPss in Sign or SignAndEncrypt; the certificates and the
trust list themselves are :mod:`agent.dcs.pki`'s.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from asyncua import Client, ua
from asyncua.crypto import security_policies
from asyncua.ua import uaerrors

from agent.dcs.failures import TRANSPORT_FAILURES
from agent.dcs.pki import (
    APP_URI,
    ServerTrust,
    ensure_client_certificate,
    store_trusted,
    trust_server_certificate,
)
from agent.errors import TransportError

__all__ = ["ClientSecurity"]

_POLICIES = {
    "Basic256Sha256": security_policies.SecurityPolicyBasic256Sha256,
    "Aes256Sha256RsaPss": security_policies.SecurityPolicyAes256Sha256RsaPss,
}
_MODES = {
    "Sign": ua.MessageSecurityMode.Sign,
    "SignAndEncrypt": ua.MessageSecurityMode.SignAndEncrypt,
}


@dataclass(frozen=True)
class ClientSecurity:
    """How a client secures its channel to one endpoint (a policy other than None).

    Attributes
    ----------
    endpoint
        ``opc.tcp://host:port/path``.
    policy, mode
        Security policy and mode names (``Basic256Sha256``, ``SignAndEncrypt``, ...).
    pki_dir
        Client certificate and the ``trusted`` folder of server certificates.
    server_certificate
        A server certificate file to trust besides the folder.
    trust_on_first_use
        Use an unknown (but valid) server certificate instead of refusing it.
    timeout_s
        Per-request timeout, s.
    """

    endpoint: str
    policy: str
    mode: str
    pki_dir: Path | None
    server_certificate: Path | None
    trust_on_first_use: bool
    timeout_s: float

    async def secure(self, client: Client) -> ServerTrust:
        """Set ``client``'s security: its certificate and key, and the server's
        certificate once checked, for the policy and mode.

        Raises
        ------
        TransportError
            No PKI directory, the server unreachable or without such an endpoint, or its
            certificate not trusted.
        """
        cert, key = await self._client_certificate()
        trust = await self._server_trust()
        await client.set_security(
            _POLICIES[self.policy],
            str(cert),
            str(key),
            server_certificate=trust.der,
            mode=_MODES[self.mode],
        )
        return trust

    async def _client_certificate(self) -> tuple[Path, Path]:
        if self.pki_dir is None:
            raise TransportError("a secure connection needs a PKI directory for its certificate")
        return await ensure_client_certificate(self.pki_dir, APP_URI)

    async def _offered_endpoint(self) -> ua.EndpointDescription:
        """The server's endpoint for this policy and mode, from GetEndpoints."""
        probe = Client(self.endpoint, timeout=self.timeout_s)
        try:
            async with asyncio.timeout(self.timeout_s * 2):
                endpoints = await probe.connect_and_get_server_endpoints()
        except (*TRANSPORT_FAILURES, uaerrors.UaError) as exc:
            raise TransportError(
                f"{self.endpoint}: cannot connect ({str(exc) or 'timed out'})"
            ) from None
        uri = _POLICIES[self.policy].URI
        match = [
            e
            for e in endpoints
            if e.SecurityPolicyUri == uri and e.SecurityMode == _MODES[self.mode]
        ]
        if not match:
            offered = sorted(
                {
                    f"{e.SecurityPolicyUri.rsplit('#', 1)[-1]}/{e.SecurityMode.name}"
                    for e in endpoints
                }
            )
            raise TransportError(
                f"{self.endpoint}: no endpoint with {self.policy}/{self.mode} (offered: {offered})"
            )
        return match[0]

    async def _server_trust(self) -> ServerTrust:
        """The server's certificate, if trusted (or new and trusted on first use) and valid."""
        endpoint = await self._offered_endpoint()
        assert self.pki_dir is not None  # _client_certificate ran first
        try:
            return await asyncio.to_thread(
                trust_server_certificate,
                endpoint.ServerCertificate,
                endpoint.Server.ApplicationUri,
                self.pki_dir / "trusted",
                extra=self.server_certificate,
                tofu=self.trust_on_first_use,
                now=datetime.now(UTC),  # certificates carry real dates: the wall clock
            )
        except TransportError as exc:
            raise type(exc)(f"{self.endpoint}: {exc}") from None

    async def store(self, client: Client, trust: ServerTrust) -> None:
        """Store a certificate trusted on first use, now that the login succeeded (else
        ``client`` is disconnected).

        Raises
        ------
        TransportError
            When the trusted folder cannot take it.
        """
        try:
            await asyncio.to_thread(store_trusted, trust)
        except OSError as exc:
            async with asyncio.timeout(self.timeout_s):
                await client.disconnect()
            raise TransportError(
                f"{self.endpoint}: cannot store the server certificate in {trust.store} "
                f"({exc.strerror or exc})"
            ) from None
