"""Certificates made on the spot for the trust tests (cryptography, no server)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from functools import cache

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import rsa
from cryptography.x509.oid import NameOID

NOW = datetime(2026, 3, 2, 8, 0, tzinfo=UTC)
SERVER_URI = "urn:stepagent:sim:fired heater"


@cache
def _key() -> rsa.RSAPrivateKey:
    return rsa.generate_private_key(public_exponent=65537, key_size=2048)


def make_certificate(
    uri: str | None = SERVER_URI,
    not_before: datetime = NOW - timedelta(days=30),
    not_after: datetime = NOW + timedelta(days=335),
) -> bytes:
    """A self-signed certificate (DER) with ``uri`` as its subjectAltName URI."""
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "test server")])
    builder = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(_key().public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
    )
    if uri is not None:
        builder = builder.add_extension(
            x509.SubjectAlternativeName(
                [x509.UniformResourceIdentifier(uri), x509.DNSName("localhost")]
            ),
            critical=False,
        )
    cert = builder.sign(_key(), hashes.SHA256())
    return cert.public_bytes(serialization.Encoding.DER)
