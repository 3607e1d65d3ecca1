"""Security of the simulated plant's server: certificate, users, policies.

The default serves Basic256Sha256 and Aes256Sha256RsaPss in Sign and SignAndEncrypt,
with username/password users and anonymous refused. The server's certificate and key
are generated on first start into ``DATA_DIR/sim/pki``. When no users are configured,
one user ``operator`` is created with a random password stored (mode 0600) in
``DATA_DIR/sim/credentials.json``; its path, never the password, is logged. The
insecure endpoint (None policy, anonymous access) listens on loopback only.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import os
import secrets
import socket
from pathlib import Path
from typing import Any

from asyncua import ua
from asyncua.crypto.cert_gen import setup_self_signed_certificate
from asyncua.crypto.permission_rules import User, UserRole
from cryptography.x509.oid import ExtendedKeyUsageOID
from pydantic import SecretStr

from agent.errors import SimulationError

__all__ = [
    "INSECURE_POLICIES",
    "SECURE_POLICIES",
    "PasswordUserManager",
    "check_insecure_host",
    "ensure_certificate",
    "ensure_users",
    "is_loopback",
]

SECURE_POLICIES = [
    ua.SecurityPolicyType.Basic256Sha256_Sign,
    ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt,
    ua.SecurityPolicyType.Aes256Sha256RsaPss_Sign,
    ua.SecurityPolicyType.Aes256Sha256RsaPss_SignAndEncrypt,
]
INSECURE_POLICIES = [ua.SecurityPolicyType.NoSecurity]


def is_loopback(host: str) -> bool:
    """Whether a listening address is loopback: 127.0.0.0/8, ``::1`` or ``localhost``.

    Parameters
    ----------
    host
        An IP address or a host name, as given to ``--host``.
    """
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # another host name: not known to stay on this machine
        return False


def check_insecure_host(host: str) -> None:
    """Refuse to serve the None policy and anonymous access beyond loopback.

    Raises
    ------
    SimulationError
        When ``host`` is not a loopback address (see :func:`is_loopback`).
    """
    if not is_loopback(host):
        raise SimulationError(
            f"the insecure endpoint (None policy, anonymous access) is served on loopback "
            f"only (127.0.0.0/8, ::1, localhost), not on host {host!r}: anyone on that "
            "network could read and write the plant without a password"
        )


class PasswordUserManager:
    """asyncua user manager: named users with passwords; anonymous only when allowed.

    Parameters
    ----------
    users
        ``{name: password}``.
    allow_anonymous
        Accept sessions without a user (``--allow-insecure`` only).
    """

    def __init__(self, users: dict[str, SecretStr], allow_anonymous: bool = False) -> None:
        self._users = dict(users)
        self._allow_anonymous = allow_anonymous

    def get_user(
        self,
        iserver: Any,
        username: str | None = None,
        password: str | None = None,
        certificate: Any = None,
    ) -> User | None:
        """Return the user for these credentials, or ``None`` to refuse the session."""
        if username is None:
            return User(role=UserRole.User, name="anonymous") if self._allow_anonymous else None
        expected = self._users.get(username)
        if expected is None or password is None:
            return None
        if hmac.compare_digest(expected.get_secret_value().encode(), password.encode()):
            return User(role=UserRole.User, name=username)
        return None


def ensure_users(
    configured: dict[str, SecretStr], data_dir: Path
) -> tuple[dict[str, SecretStr], Path | None]:
    """The configured users, or a generated ``operator`` user kept in the data directory.

    Parameters
    ----------
    configured
        Users from settings (``STEPAGENT_SIM_USERS``).
    data_dir
        The data directory.

    Returns
    -------
    tuple
        The users, and the credentials file when one was used (else ``None``).
    """
    if configured:
        return dict(configured), None
    path = data_dir / "sim" / "credentials.json"
    if path.is_file():
        stored = json.loads(path.read_text(encoding="utf-8"))
        return {k: SecretStr(v) for k, v in stored.items()}, path
    path.parent.mkdir(parents=True, exist_ok=True)
    users = {"operator": secrets.token_urlsafe(18)}
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        json.dump(users, fh)
    return {k: SecretStr(v) for k, v in users.items()}, path


async def ensure_certificate(pki_dir: Path, app_uri: str) -> tuple[Path, Path]:
    """Generate the server's key and certificate on first use (valid one year).

    Parameters
    ----------
    pki_dir
        Directory for ``server-key.pem`` and ``server-cert.der``.
    app_uri
        The application URI written into the certificate.

    Returns
    -------
    tuple of Path
        The certificate and key files.
    """
    await asyncio.to_thread(pki_dir.mkdir, parents=True, exist_ok=True)
    key, cert = pki_dir / "server-key.pem", pki_dir / "server-cert.der"
    await setup_self_signed_certificate(
        key,
        cert,
        app_uri,
        socket.gethostname(),
        [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH],
        {"countryName": "CH", "organizationName": "stepagent", "commonName": "stepagent sim"},
    )
    os.chmod(key, 0o600)
    return cert, key
