"""A throwaway certificate authority for TLS tests: a CA, a server certificate for 127.0.0.1
and localhost, and client certificates by common name (EC P-256, valid for an hour), written
as PEM files (keys unencrypted PKCS#8, as Zenoh reads them)."""

from __future__ import annotations

import datetime
import ipaddress
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

__all__ = ["CertPair", "TestCA"]

VALID_FOR = datetime.timedelta(hours=1)
"""How long the certificates are valid; the tests are over long before."""
CLOCK_SLACK = datetime.timedelta(minutes=5)
"""Valid from this long ago, so a clock a little behind still accepts them."""


@dataclass(frozen=True, slots=True, kw_only=True)
class CertPair:
    """A certificate and its private key, as files."""

    certificate: Path
    private_key: Path


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _key_usage(*, ca: bool) -> x509.KeyUsage:
    return x509.KeyUsage(digital_signature=True, key_cert_sign=ca, crl_sign=ca,
                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                         key_agreement=False, encipher_only=False, decipher_only=False)


def _builder(subject: x509.Name, public_key: ec.EllipticCurvePublicKey, *,
             issuer: x509.Name) -> x509.CertificateBuilder:
    now = datetime.datetime.now(datetime.UTC)
    return (x509.CertificateBuilder().subject_name(subject).issuer_name(issuer)
            .public_key(public_key).serial_number(x509.random_serial_number())
            .not_valid_before(now - CLOCK_SLACK).not_valid_after(now + VALID_FOR))


class TestCA:
    """A CA whose files live under ``folder``; :meth:`issue` signs leaf certificates."""

    __test__ = False  # not a pytest test class

    def __init__(self, folder: Path, *, common_name: str = "rgbd-detect test CA") -> None:
        self.folder = folder
        self._key = ec.generate_private_key(ec.SECP256R1())
        name = _name(common_name)
        self._cert = _builder(name, self._key.public_key(), issuer=name) \
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True) \
            .add_extension(_key_usage(ca=True), critical=True) \
            .sign(self._key, hashes.SHA256())
        folder.mkdir(parents=True, exist_ok=True)
        self.certificate = folder / "ca.pem"
        self.certificate.write_bytes(self._cert.public_bytes(serialization.Encoding.PEM))

    def issue(self, stem: str, *, common_name: str, server: bool = False) -> CertPair:
        """A certificate for ``common_name`` signed by this CA, as ``stem.pem`` and
        ``stem.key``; ``server`` makes it a server's, for 127.0.0.1 and localhost."""
        key = ec.generate_private_key(ec.SECP256R1())
        usage = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
        builder = _builder(_name(common_name), key.public_key(), issuer=self._cert.subject) \
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True) \
            .add_extension(_key_usage(ca=False), critical=True) \
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        if server:
            builder = builder.add_extension(x509.SubjectAlternativeName(
                [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                critical=False)
        pair = CertPair(certificate=self.folder / f"{stem}.pem", private_key=self.folder / f"{stem}.key")
        pair.certificate.write_bytes(builder.sign(self._key, hashes.SHA256())
                                     .public_bytes(serialization.Encoding.PEM))
        pair.private_key.write_bytes(key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))
        return pair
