"""The agent's PKI directory: a private key others cannot read, and server certificates
checked (dates, application URI) before they are used or trusted."""

from __future__ import annotations

import asyncio
import os
import stat
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path

import pytest

from agent.dcs.pki import (
    check_server_certificate,
    ensure_client_certificate,
    store_trusted,
    trust_server_certificate,
)
from agent.errors import ServerCertificateError, TransportError

from .certs import NOW, SERVER_URI, make_certificate

TIMEOUT = 30.0  # s, for making the client certificate


def mode(path: Path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask_022() -> Iterator[None]:
    """The usual umask, so files are created group- and world-readable unless fixed."""
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


# ------------------------------------------------------------------ the client's key


@pytest.mark.asyncio
@pytest.mark.usefixtures("umask_022")
async def test_a_new_client_key_is_0600_in_a_0700_directory(tmp_path: Path) -> None:
    """The key made on first use is readable by its owner only, and so is its directory."""
    pki = tmp_path / "data" / "pki"
    async with asyncio.timeout(TIMEOUT):
        cert, key = await ensure_client_certificate(pki)
    assert cert.is_file()
    assert mode(key) == 0o600
    assert mode(pki) == 0o700


@pytest.mark.asyncio
@pytest.mark.usefixtures("umask_022")
async def test_an_existing_key_readable_by_others_is_made_private(tmp_path: Path) -> None:
    """A key and directory left group/world-readable are set back to 0600 and 0700, key kept."""
    pki = tmp_path / "pki"
    async with asyncio.timeout(TIMEOUT):
        _cert, key = await ensure_client_certificate(pki)
    before = key.read_bytes()
    key.chmod(0o644)
    pki.chmod(0o755)
    async with asyncio.timeout(TIMEOUT):
        await ensure_client_certificate(pki)
    assert mode(key) == 0o600
    assert mode(pki) == 0o700
    assert key.read_bytes() == before


# ------------------------------------------------------------------ the pure check


def test_a_current_certificate_naming_the_server_passes() -> None:
    """Valid now and naming the endpoint's application URI: its facts are returned."""
    der = make_certificate()
    facts = check_server_certificate(der, SERVER_URI, NOW)
    assert SERVER_URI in facts.uris
    assert facts.not_before < NOW < facts.not_after
    assert len(facts.sha256) == 64


@pytest.mark.parametrize(
    ("der", "why"),
    [
        (make_certificate(not_after=NOW - timedelta(days=1)), "expired on 2026-03-01"),
        (make_certificate(not_before=NOW + timedelta(days=2)), "not valid before 2026-03-04"),
        (make_certificate(uri="urn:evil:server"), "'urn:evil:server'"),
        (make_certificate(uri=None), "names no application URI"),
        (b"\x30\x03abc", "not an X.509 certificate"),
    ],
    ids=["expired", "not-yet-valid", "other-uri", "no-uri", "garbage"],
)
def test_a_bad_certificate_is_refused_saying_why(der: bytes, why: str) -> None:
    """Expired, not yet valid, another application's or unreadable: refused with the reason."""
    with pytest.raises(ServerCertificateError, match=why) as info:
        check_server_certificate(der, SERVER_URI, NOW)
    assert "\n" not in str(info.value)


def test_a_refused_certificate_is_a_transport_error() -> None:
    """ServerCertificateError is a TransportError, so every caller of connect() handles it."""
    assert issubclass(ServerCertificateError, TransportError)


def test_a_certificate_followed_by_its_chain_is_read_by_its_first() -> None:
    """A server certificate sent with its chain appended is checked as the leading one."""
    der = make_certificate() + make_certificate(uri="urn:some:ca")
    assert SERVER_URI in check_server_certificate(der, SERVER_URI, NOW).uris


# ------------------------------------------------------------------ the trust list


def test_an_expired_trusted_certificate_is_refused_naming_its_file(tmp_path: Path) -> None:
    """A certificate on the trust list that has expired is refused, naming the file."""
    der = make_certificate(not_after=NOW - timedelta(hours=1))
    trusted = tmp_path / "trusted"
    trusted.mkdir()
    (trusted / "old.der").write_bytes(der)
    with pytest.raises(ServerCertificateError, match="expired") as info:
        trust_server_certificate(der, SERVER_URI, trusted, now=NOW)
    assert str(trusted / "old.der") in str(info.value)


def test_a_trusted_certificate_is_used_and_nothing_stored(tmp_path: Path) -> None:
    """A current certificate on the trust list is trusted as it is."""
    der = make_certificate()
    trusted = tmp_path / "trusted"
    trusted.mkdir()
    (trusted / "server.der").write_bytes(der)
    trust = trust_server_certificate(der, SERVER_URI, trusted, now=NOW)
    assert trust.der == der
    assert trust.store is None


def test_the_plan_s_certificate_file_is_trusted_too(tmp_path: Path) -> None:
    """The plan's server_certificate file counts as trusted."""
    der = make_certificate()
    extra = tmp_path / "server.der"
    extra.write_bytes(der)
    trust = trust_server_certificate(der, SERVER_URI, tmp_path / "trusted", extra=extra, now=NOW)
    assert trust.store is None


def test_a_missing_plan_certificate_file_is_named(tmp_path: Path) -> None:
    """A plan's server_certificate that cannot be read is refused naming the file."""
    extra = tmp_path / "missing.der"
    with pytest.raises(ServerCertificateError, match=r"missing\.der"):
        trust_server_certificate(
            make_certificate(), SERVER_URI, tmp_path / "trusted", extra=extra, now=NOW
        )


def test_an_unknown_certificate_is_refused_without_trust_on_first_use(tmp_path: Path) -> None:
    """Without trust on first use an unknown certificate is refused and nothing is written."""
    with pytest.raises(ServerCertificateError, match="not trusted"):
        trust_server_certificate(make_certificate(), SERVER_URI, tmp_path / "trusted", now=NOW)
    assert not (tmp_path / "trusted").exists()


def test_trust_on_first_use_only_says_where_to_store(tmp_path: Path) -> None:
    """On first use the certificate is checked and a place named, but not written yet."""
    der = make_certificate()
    trusted = tmp_path / "trusted"
    trust = trust_server_certificate(der, SERVER_URI, trusted, tofu=True, now=NOW)
    assert trust.store is not None
    assert trust.store.parent == trusted
    assert not trusted.exists()
    store_trusted(trust)
    assert trust.store.read_bytes() == der


@pytest.mark.parametrize(
    "der",
    [make_certificate(not_after=NOW - timedelta(days=1)), make_certificate(uri="urn:evil")],
    ids=["expired", "other-uri"],
)
def test_trust_on_first_use_refuses_a_bad_certificate(tmp_path: Path, der: bytes) -> None:
    """An expired or another application's certificate is not trusted on first use either."""
    with pytest.raises(ServerCertificateError):
        trust_server_certificate(der, SERVER_URI, tmp_path / "trusted", tofu=True, now=NOW)
    assert not (tmp_path / "trusted").exists()
