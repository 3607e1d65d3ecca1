"""The agent's PKI directory: its own key and certificate.

Layout of ``DATA_DIR/pki`` (mode 0700)::

    client-key.pem     the agent's private key, mode 0600, made on first use
    client-cert.der    its self-signed certificate (application URI urn:stepagent:agent)
    trusted/*.der      server certificates the agent trusts, one file each
"""

from __future__ import annotations

import asyncio
import socket
import stat
from pathlib import Path

from asyncua.crypto.cert_gen import setup_self_signed_certificate
from cryptography.x509.oid import ExtendedKeyUsageOID

from agent.logs import get_logger

__all__ = [
    "APP_URI",
    "ensure_client_certificate",
]

APP_URI = "urn:stepagent:agent"
_log = get_logger(__name__)
_PRIVATE_DIR = 0o700
_PRIVATE_FILE = 0o600


# ------------------------------------------------------------------ the agent's key


def _make_private(path: Path, wanted: int) -> None:
    """Set ``path`` to ``wanted`` if group or others have any access, and say so."""
    current = stat.S_IMODE(path.stat().st_mode)
    if current & 0o077:
        path.chmod(wanted)
        _log.warning(
            "access by group and others removed",
            path=str(path),
            was=oct(current),
            now=oct(wanted),
        )


def _private_directory(path: Path) -> None:
    path.mkdir(mode=_PRIVATE_DIR, parents=True, exist_ok=True)
    _make_private(path, _PRIVATE_DIR)


async def ensure_client_certificate(pki_dir: Path, app_uri: str = APP_URI) -> tuple[Path, Path]:
    """The agent's certificate and private key, made on first use.

    The directory is made (or set) 0700 before the key is written into it, and the key
    is set 0600 — also a key that already existed with wider permissions: it is the
    agent's own file, so it is fixed and a warning logged rather than the test refused.

    Parameters
    ----------
    pki_dir
        The PKI directory (``DATA_DIR/pki``).
    app_uri
        The application URI written into the certificate.

    Returns
    -------
    tuple of Path
        ``client-cert.der`` and ``client-key.pem``.
    """
    await asyncio.to_thread(_private_directory, pki_dir)
    cert, key = pki_dir / "client-cert.der", pki_dir / "client-key.pem"
    await setup_self_signed_certificate(
        key,
        cert,
        app_uri,
        socket.gethostname(),
        [ExtendedKeyUsageOID.CLIENT_AUTH],
        {"commonName": "stepagent"},
    )
    await asyncio.to_thread(_make_private, key, _PRIVATE_FILE)
    return cert, key
