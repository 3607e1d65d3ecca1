"""The agent's PKI directory: its own key and certificate, and the servers it trusts.

Layout of ``DATA_DIR/pki`` (mode 0700)::

    client-key.pem     the agent's private key, mode 0600, made on first use
    client-cert.der    its self-signed certificate (application URI urn:stepagent:agent)
    trusted/*.der      server certificates the agent trusts, one file each

A server certificate is used only while it is valid (notBefore <= now <= notAfter) and
only when its subjectAltName names the application URI the endpoint announces
(``EndpointDescription.Server.ApplicationUri``), whether it is on the trust list, in the
plan's file, or offered on first use. Trusted on first use, it is written to
``trusted/`` only by :func:`store_trusted`, which the client calls once the session is
activated and the user logged in: a refused login trusts nothing.

Certificates are checked against the wall clock, never the simulation clock: their
dates are real ones.
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import socket
import stat
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from asyncua.crypto.cert_gen import setup_self_signed_certificate
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID

from agent.errors import ServerCertificateError
from agent.logs import get_logger

__all__ = [
    "APP_URI",
    "CertificateFacts",
    "ServerTrust",
    "check_server_certificate",
    "ensure_client_certificate",
    "store_trusted",
    "trust_server_certificate",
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


# ------------------------------------------------------------------ server certificates


@dataclass(frozen=True)
class CertificateFacts:
    """What the agent checks in a server certificate.

    Attributes
    ----------
    sha256
        SHA-256 fingerprint of the certificate's DER, hex.
    not_before, not_after
        Validity period (UTC).
    uris
        The subjectAltName URIs (the application URIs it was issued for).
    """

    sha256: str
    not_before: datetime
    not_after: datetime
    uris: tuple[str, ...]


def _leading_certificate(der: bytes) -> bytes:
    """The first certificate of a DER blob a server may have sent with its chain."""
    if len(der) < 2 or der[0] != 0x30:  # not a SEQUENCE: let the parser say so
        return der
    if der[1] < 0x80:
        return der[: 2 + der[1]]
    size = der[1] & 0x7F
    return der[: 2 + size + int.from_bytes(der[2 : 2 + size], "big")]


def _parse(der: bytes, what: str) -> x509.Certificate:
    try:
        return x509.load_der_x509_certificate(_leading_certificate(der))
    except ValueError:
        raise ServerCertificateError(
            f"{what} is not an X.509 certificate (SHA-256 {hashlib.sha256(der).hexdigest()})"
        ) from None


def _uris(cert: x509.Certificate) -> tuple[str, ...]:
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName)
    except x509.ExtensionNotFound:
        return ()
    return tuple(san.value.get_values_for_type(x509.UniformResourceIdentifier))


def _stamp(when: datetime) -> str:
    return when.strftime("%Y-%m-%d %H:%M UTC")


def check_server_certificate(
    der: bytes, application_uri: str, now: datetime, what: str = "the server certificate"
) -> CertificateFacts:
    """Check that a server certificate is valid now and names the server's application.

    Parameters
    ----------
    der
        The certificate, DER (``EndpointDescription.ServerCertificate``; a chain after
        it is ignored).
    application_uri
        The application URI the endpoint announces (``EndpointDescription.Server.
        ApplicationUri``); a subjectAltName URI of the certificate must equal it.
    now
        The current time, timezone-aware.
    what
        How messages name the certificate (``the trusted certificate trusted/x.der``).

    Returns
    -------
    CertificateFacts
        Its fingerprint, validity and URIs.

    Raises
    ------
    ServerCertificateError
        When it cannot be read, has expired, is not valid yet, or names another
        application (or none).
    """
    cert = _parse(der, what)
    facts = CertificateFacts(
        hashlib.sha256(der).hexdigest(),
        cert.not_valid_before_utc,
        cert.not_valid_after_utc,
        _uris(cert),
    )
    short = f"SHA-256 {facts.sha256[:16]}"
    if now > facts.not_after:
        raise ServerCertificateError(
            f"{what} expired on {_stamp(facts.not_after)} ({short}); the server needs a "
            "new certificate (then trust that one)"
        )
    if now < facts.not_before:
        raise ServerCertificateError(
            f"{what} is not valid before {_stamp(facts.not_before)} ({short}); check the "
            "clocks of this machine and of the server"
        )
    if not facts.uris:
        raise ServerCertificateError(
            f"{what} names no application URI (subjectAltName URI) ({short}); the server "
            f"says it is {application_uri!r}"
        )
    if application_uri not in facts.uris:
        shown = ", ".join(repr(u) for u in facts.uris)
        raise ServerCertificateError(
            f"{what} was issued for {shown}, but the server says it is {application_uri!r} "
            f"({short}): it is not this server's certificate"
        )
    return facts


@dataclass(frozen=True)
class ServerTrust:
    """A server certificate the agent may use, and whether it still has to be stored.

    Attributes
    ----------
    der
        The certificate as the server sent it.
    facts
        What was checked.
    store
        Where to write it once the login succeeded (trust on first use), else ``None``.
    """

    der: bytes
    facts: CertificateFacts
    store: Path | None


def _known(trusted_dir: Path, extra: Path | None) -> dict[bytes, Path]:
    known = {p.read_bytes(): p for p in sorted(trusted_dir.glob("*.der"))}
    if extra is not None:
        try:
            known.setdefault(extra.read_bytes(), extra)
        except OSError as exc:
            raise ServerCertificateError(
                f"cannot read the plan's server_certificate {extra} ({exc.strerror or exc})"
            ) from None
    return known


def trust_server_certificate(
    der: bytes,
    application_uri: str,
    trusted_dir: Path,
    *,
    extra: Path | None = None,
    tofu: bool = False,
    now: datetime,
) -> ServerTrust:
    """Decide whether the certificate a server offers may be used.

    Parameters
    ----------
    der
        The certificate the endpoint offers.
    application_uri
        The application URI the endpoint announces.
    trusted_dir
        The trust list (``DATA_DIR/pki/trusted``); read, never written here.
    extra
        A certificate file to trust besides the folder (the plan's ``server_certificate``).
    tofu
        Trust on first use: an unknown certificate may be used, and is to be stored
        after the login (see :func:`store_trusted`).
    now
        The current time (wall clock), timezone-aware.

    Returns
    -------
    ServerTrust
        The certificate, its facts, and where to store it (trust on first use only).

    Raises
    ------
    ServerCertificateError
        When it is unknown and trust on first use is off, or when it fails
        :func:`check_server_certificate` (a trusted one names its file).
    """
    fingerprint = hashlib.sha256(der).hexdigest()
    source = _known(trusted_dir, extra).get(der)
    if source is not None:
        facts = check_server_certificate(
            der, application_uri, now, f"the trusted certificate {source}"
        )
        return ServerTrust(der, facts, None)
    if not tofu:
        raise ServerCertificateError(
            f"server certificate not trusted (SHA-256 {fingerprint}); put it in "
            f"{trusted_dir} or set trust_on_first_use in the plan"
        )
    facts = check_server_certificate(
        der, application_uri, now, "the server certificate offered on first use"
    )
    return ServerTrust(der, facts, trusted_dir / f"{fingerprint[:16]}.der")


def store_trusted(trust: ServerTrust) -> None:
    """Write a certificate trusted on first use into the trusted folder (atomically).

    Call it only once the session is activated and the user logged in.
    """
    if trust.store is None:
        return
    trust.store.parent.mkdir(mode=_PRIVATE_DIR, parents=True, exist_ok=True)
    tmp = trust.store.with_suffix(".tmp")
    tmp.write_bytes(trust.der)
    os.replace(tmp, trust.store)
    _log.warning(
        "server certificate trusted on first use",
        sha256=trust.facts.sha256,
        uris=list(trust.facts.uris),
        path=str(trust.store),
    )
