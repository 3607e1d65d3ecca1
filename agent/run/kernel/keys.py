"""The agent's signing key and the hashes an approval binds.

:class:`ApprovalKeys` is the Ed25519 key pair that signs approvals and spends, created
0600 in ``DATA_DIR/keys`` and refused when others can read it; :func:`plan_hash` is the
SHA-256 of a plan's validated content and :func:`file_sha256` of a plan file's bytes.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import stat
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import (
    Ed25519PrivateKey,
    Ed25519PublicKey,
)

from agent.errors import ApprovalError
from agent.plan import Plan
from agent.run.record.durable import fsync_dir

__all__ = ["ApprovalKeys", "content_hash", "file_sha256", "plan_hash"]

_KEY_FILE = "approval-ed25519.pem"


def content_hash(content: Mapping[str, Any]) -> str:
    """SHA-256 of a plan's content as dumped (canonical JSON, keys sorted)."""
    text = json.dumps(content, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def plan_hash(plan: Plan) -> str:
    """SHA-256 of the plan's validated content (:func:`content_hash` of its dump)."""
    return content_hash(plan.model_dump(mode="json"))


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes (a plan file, as the operator saw it)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


class ApprovalKeys:
    """The agent's Ed25519 key pair that signs and verifies approvals.

    Parameters
    ----------
    private
        The private key.
    """

    def __init__(self, private: Ed25519PrivateKey) -> None:
        self._private = private
        self.public: Ed25519PublicKey = private.public_key()
        raw = self.public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
        self.key_id = hashlib.sha256(raw).hexdigest()[:16]

    @classmethod
    def ephemeral(cls) -> ApprovalKeys:
        """A key that lives in memory only (simulations, benches, tests): what it signs
        verifies in this process alone, so its runs are recovered by nobody else."""
        return cls(Ed25519PrivateKey.generate())

    @classmethod
    def load_or_create(cls, directory: Path) -> ApprovalKeys:
        """The key in ``directory`` (``approval-ed25519.pem``, mode 0600), created when
        missing (the directory 0700).

        Raises
        ------
        ApprovalError
            When the key file is readable by others, or not an Ed25519 private key.
        """
        directory.mkdir(parents=True, exist_ok=True, mode=0o700)
        path = directory / _KEY_FILE
        if not path.exists():
            key = Ed25519PrivateKey.generate()
            pem = key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption(),
            )
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            except FileExistsError:
                return cls.load_or_create(directory)  # another process made it meanwhile
            try:
                os.write(fd, pem)
                os.fsync(fd)
            finally:
                os.close(fd)
            fsync_dir(directory)
            return cls(key)
        if stat.S_IMODE(path.stat().st_mode) & 0o077:
            raise ApprovalError(
                f"{path}: the approval key is readable by others "
                f"(mode {stat.S_IMODE(path.stat().st_mode):o}); chmod 600 it"
            )
        try:
            loaded = serialization.load_pem_private_key(path.read_bytes(), password=None)
        except ValueError:
            raise ApprovalError(f"{path}: not a PEM private key") from None
        if not isinstance(loaded, Ed25519PrivateKey):
            raise ApprovalError(f"{path}: not an Ed25519 key")
        return cls(loaded)

    def sign(self, payload: bytes) -> str:
        """The signature of ``payload``, base64."""
        return base64.b64encode(self._private.sign(payload)).decode()

    def verifies(self, payload: bytes, signature: str) -> bool:
        """The signature is this key's, of exactly ``payload``."""
        try:
            self.public.verify(base64.b64decode(signature, validate=True), payload)
        except (InvalidSignature, ValueError):
            return False
        return True
