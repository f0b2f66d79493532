"""Throwaway TLS certificates for a secure swarm on loopback: one CA and one server certificate
for the NM's router, made for one run with the ``cryptography`` package.

rustls (Zenoh's TLS) refuses a self-signed certificate used as its own root, so the server
certificate (``basicConstraints=CA:FALSE``, subjectAltName ``DNS:localhost`` and
``IP:127.0.0.1``) is signed by a separate CA certificate, which the clients trust. The router
listens on ``tls/127.0.0.1:PORT``; clients connect to ``tls/localhost:PORT`` (the name is
checked against the certificate).
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

#: how long the certificates of one run are valid
VALID_DAYS = 2


@dataclass(frozen=True)
class TlsFiles:
    """PEM files of one run: the CA certificate (clients), the server key and certificate (router)."""

    ca_certificate: Path
    server_key: Path
    server_certificate: Path


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write(path: Path, data: bytes, mode: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def generate_tls(directory: str | os.PathLike) -> TlsFiles:
    """A fresh CA and a server certificate for localhost / 127.0.0.1 in ``directory`` (keys 0600)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=VALID_DAYS)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(_name("atm4d run CA")).issuer_name(_name("atm4d run CA"))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    key = ec.generate_private_key(ec.SECP256R1())
    san = x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))])
    cert = (x509.CertificateBuilder().subject_name(_name("localhost")).issuer_name(ca.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(san, critical=False)
            .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
            .sign(ca_key, hashes.SHA256()))
    files = TlsFiles(d / "tls_ca.pem", d / "tls_server.key", d / "tls_server.pem")
    _write(files.ca_certificate, ca.public_bytes(serialization.Encoding.PEM), 0o644)
    _write(files.server_key, key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                               serialization.NoEncryption()), 0o600)
    _write(files.server_certificate, cert.public_bytes(serialization.Encoding.PEM), 0o644)
    return files


def tls_endpoint(endpoint: str, *, client: bool) -> str:
    """``tcp/127.0.0.1:PORT`` as the TLS endpoint of the router (``tls/127.0.0.1:PORT``) or of a
    client (``tls/localhost:PORT``: the name the server certificate holds)."""
    scheme, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if scheme not in ("tcp", "tls") or not port:
        raise ValueError(f"not a tcp/tls endpoint: {endpoint!r}")
    if client and host in ("127.0.0.1", "localhost"):
        host = "localhost"
    return f"tls/{host}:{port}"
