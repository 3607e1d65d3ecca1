"""The agent's PKI directory: a private key others cannot read."""

from __future__ import annotations

import asyncio
import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.dcs.pki import ensure_client_certificate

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
