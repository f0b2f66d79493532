"""Signed NM messages: the NM signs every message it publishes (grants, acks, rejects, commits,
status) with an Ed25519 key, and agents take only what verifies with the NM's public key.

The envelope is ``SIGNED_MAGIC + signature (64 bytes) + body``, where ``body`` is the message as
:func:`~atm4d.common.wire.codec.encode` makes it and the signature covers
``SIGN_CONTEXT + key expression + NUL + body``: a signed message cannot be moved to another key
(a grant for uav1 replayed on uav2's key fails), and ``SIGNED_MAGIC`` starts with 0xc1, the one
byte msgpack never uses, so no unsigned message can look signed. Observers that do not verify
(recorders, tests) decode the body as usual: :func:`~atm4d.common.wire.fields.unpack` skips the
envelope.

The key pair is made for one run (by the launcher, or by the NM when it starts without a key
file) and the public key reaches the agents out of band (a file named on their command line),
so a message signed in an earlier run never verifies in this one: replays across runs are
refused by the signature alone; within a run, agents refuse commits older than what they hold.
"""

from __future__ import annotations

import os
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from atm4d.common.errors import ConfigError, ProtocolError
from atm4d.common.wire.messages import MAX_PAYLOAD_BYTES, SIG_LEN, SIGNED_MAGIC

SIGN_CONTEXT = b"atm4d/1 nm-signed\0"


def _signed_bytes(key_expr: str, body: bytes) -> bytes:
    return SIGN_CONTEXT + key_expr.encode("utf-8") + b"\0" + body


def _read(path: str | os.PathLike, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read the {what} {str(path)!r}: {exc}") from None


def public_key_path(private_path: str | os.PathLike) -> Path:
    """Where the public half of a key file lives: ``FILE.pub``."""
    return Path(f"{private_path}.pub")


class NmVerifier:
    """The NM's public key, as an agent holds it."""

    def __init__(self, public_key: Ed25519PublicKey) -> None:
        self._key = public_key

    @classmethod
    def from_pem(cls, data: bytes, what: str = "NM public key") -> "NmVerifier":
        try:
            key = serialization.load_pem_public_key(data)
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"not a PEM public key ({what}): {exc}") from None
        if not isinstance(key, Ed25519PublicKey):
            raise ConfigError(f"{what} is not an Ed25519 public key")
        return cls(key)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "NmVerifier":
        """The public key file (PEM) an NM or the launcher wrote."""
        return cls.from_pem(_read(path, "NM public key"), str(path))

    def pem(self) -> bytes:
        return self._key.public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo)

    def open(self, key_expr: str, payload: bytes) -> bytes:
        """The body of a payload signed for ``key_expr`` by this key; ProtocolError (``unsigned``
        or ``bad_signature``) otherwise."""
        if isinstance(payload, (bytearray, memoryview)):
            payload = bytes(payload)
        if not isinstance(payload, bytes) or not payload.startswith(SIGNED_MAGIC):
            raise ProtocolError("unsigned: NM messages must be signed", code="unsigned")
        if len(payload) > MAX_PAYLOAD_BYTES + len(SIGNED_MAGIC) + SIG_LEN:
            raise ProtocolError(f"signed payload of {len(payload)} bytes exceeds the cap", code="too_large")
        head = len(SIGNED_MAGIC)
        sig, body = payload[head:head + SIG_LEN], payload[head + SIG_LEN:]
        try:
            self._key.verify(sig, _signed_bytes(key_expr, body))
        except InvalidSignature:
            raise ProtocolError("bad_signature: not signed by this run's NM key", code="bad_signature") from None
        return body


class NmSigner:
    """The NM's private key."""

    def __init__(self, private_key: Ed25519PrivateKey) -> None:
        self._key = private_key

    @classmethod
    def generate(cls) -> "NmSigner":
        """A fresh key pair (one per run)."""
        return cls(Ed25519PrivateKey.generate())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "NmSigner":
        try:
            key = serialization.load_pem_private_key(_read(path, "NM signing key"), password=None)
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"not a PEM private key: {str(path)!r}: {exc}") from None
        if not isinstance(key, Ed25519PrivateKey):
            raise ConfigError(f"{str(path)!r} is not an Ed25519 private key")
        return cls(key)

    @classmethod
    def load_or_create(cls, path: str | os.PathLike) -> "NmSigner":
        """The key in ``path``, or a new one written there (mode 0600, public half in ``FILE.pub``)."""
        if Path(path).exists():
            return cls.load(path)
        signer = cls.generate()
        signer.save(path)
        return signer

    def save(self, path: str | os.PathLike) -> Path:
        """Write the private key (0600, replacing any old one) and its public half; returns the
        public key's path."""
        pem = self._key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                      serialization.NoEncryption())
        tmp = Path(f"{path}.tmp{os.getpid()}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(pem)
        os.replace(tmp, path)
        pub = public_key_path(path)
        pub.write_bytes(self.verifier().pem())
        return pub

    def verifier(self) -> NmVerifier:
        return NmVerifier(self._key.public_key())

    def sign(self, key_expr: str, body: bytes) -> bytes:
        """The signed envelope of ``body`` for publication on ``key_expr``."""
        return SIGNED_MAGIC + self._key.sign(_signed_bytes(key_expr, body)) + body
