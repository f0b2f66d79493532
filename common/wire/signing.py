"""Signed messages: the NM signs every message it publishes (grants, acks, rejects, commits,
status) with an Ed25519 key, and agents take only what verifies with the NM's public key; an
airspace authority signs the zones it publishes (:class:`AuthoritySigner`) with its own key, and
the NM takes only what verifies with the authority's public key. Both are one recipe (the
envelope, the stamp, the key files), each with its own signing context, so a message one role
signed can never verify as the other's even under the same key pair.

The envelope is ``SIGNED_MAGIC + signature (64 bytes) + run id (16 bytes) + seq (8 bytes) + body``,
where ``body`` is the message as :func:`~atm4d.common.wire.codec.encode` makes it and the
signature covers ``context + key expression + NUL + run id + seq + body`` (``context``:
:data:`SIGN_CONTEXT` for the NM, :data:`AUTHORITY_CONTEXT` for an authority):

* a signed message cannot be moved to another key (a grant for uav1 replayed on uav2's key fails);
* the *run id* is chosen at random when the NM starts (an NM recovered from its journal keeps
  its run's), so a message of another run is told apart even when the key is reused;
* ``seq`` increases with every message the NM signs for one key, and is at least the NM's wall
  clock in nanoseconds when it signs (so it keeps increasing across a restart of the same run,
  and says when a message was signed): an agent refuses a message signed before its own first
  request (:data:`CLOCK_SKEW_NS` allowed between the NM's clock and its own), so nothing
  captured earlier -- in an earlier run under the same key, or earlier in this one -- binds or
  moves it, and one whose ``seq`` is not above the last it took on that key (a replay within
  the run).

``SIGNED_MAGIC`` starts with 0xc1, the one byte msgpack never uses, so no unsigned message can
look signed. Observers that do not verify (recorders, tests) decode the body as usual:
:func:`~atm4d.common.wire.fields.unpack` skips the envelope.

The key pair is made for one run by default (by the launcher, or by the NM when it starts
without a key file) and the public key reaches the agents out of band (a file named on their
command line); a key reused across runs is still bound to each run by its run id. An
authority's key pair is its own (``atm4d zones keygen``, or made by the traffic launcher for one
session); the NM is given its public half (``atm4d nm --authority-key FILE.pub``), and the
authority signs for the NM's run id, which it reads from the envelope of any NM message.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from atm4d.common.errors import ConfigError, ProtocolError
from atm4d.common.wire.messages import (MAX_PAYLOAD_BYTES, RUN_ID_LEN, SIG_LEN, SIGNED_HEAD_LEN, SIGNED_MAGIC,
                                        STAMP_SEQ_LEN)

SIGN_CONTEXT = b"atm4d/2 nm-signed\0"
AUTHORITY_CONTEXT = b"atm4d/2 authority-signed\0"
#: how far the NM's wall clock may be behind an agent's: a message signed more than this before the
#: agent's first request is a replay (hosts of one deployment keep their clocks in step, e.g. NTP)
CLOCK_SKEW_NS = 500_000_000


def _signed_bytes(context: bytes, key_expr: str, stamp: bytes, body: bytes) -> bytes:
    return context + key_expr.encode("utf-8") + b"\0" + stamp + body


@dataclass(frozen=True)
class Signed:
    """What a verified envelope holds: the NM's run id, the message's sequence on its key, the body."""

    run_id: bytes
    seq: int
    body: bytes


def _read(path: str | os.PathLike, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read the {what} {str(path)!r}: {exc}") from None


def public_key_path(private_path: str | os.PathLike) -> Path:
    """Where the public half of a key file lives: ``FILE.pub``."""
    return Path(f"{private_path}.pub")


class NmVerifier:
    """The NM's public key, as an agent holds it (a subclass names another signer's role)."""

    CONTEXT = SIGN_CONTEXT
    WHO = "NM"

    def __init__(self, public_key: Ed25519PublicKey) -> None:
        self._key = public_key

    @classmethod
    def from_pem(cls, data: bytes, what: str | None = None) -> "NmVerifier":
        what = what or f"{cls.WHO} public key"
        try:
            key = serialization.load_pem_public_key(data)
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"not a PEM public key ({what}): {exc}") from None
        if not isinstance(key, Ed25519PublicKey):
            raise ConfigError(f"{what} is not an Ed25519 public key")
        return cls(key)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "NmVerifier":
        """The public key file (PEM) the signer or the launcher wrote."""
        return cls.from_pem(_read(path, f"{cls.WHO} public key"), str(path))

    def pem(self) -> bytes:
        return self._key.public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo)

    def open(self, key_expr: str, payload: bytes) -> Signed:
        """The run id, sequence and body of a payload signed for ``key_expr`` by this key;
        ProtocolError (``unsigned`` or ``bad_signature``) otherwise."""
        if isinstance(payload, (bytearray, memoryview)):
            payload = bytes(payload)
        if not isinstance(payload, bytes) or not payload.startswith(SIGNED_MAGIC):
            raise ProtocolError(f"unsigned: {self.WHO} messages must be signed", code="unsigned")
        if len(payload) > MAX_PAYLOAD_BYTES + SIGNED_HEAD_LEN:
            raise ProtocolError(f"signed payload of {len(payload)} bytes exceeds the cap", code="too_large")
        if len(payload) < SIGNED_HEAD_LEN:
            raise ProtocolError("bad_signature: a signed envelope cut short", code="bad_signature")
        head = len(SIGNED_MAGIC)
        sig, stamp, body = payload[head:head + SIG_LEN], payload[head + SIG_LEN:SIGNED_HEAD_LEN], \
            payload[SIGNED_HEAD_LEN:]
        try:
            self._key.verify(sig, _signed_bytes(self.CONTEXT, key_expr, stamp, body))
        except InvalidSignature:
            raise ProtocolError(f"bad_signature: not signed by this {self.WHO} key", code="bad_signature") from None
        return Signed(stamp[:RUN_ID_LEN], int.from_bytes(stamp[RUN_ID_LEN:], "big"), body)


class NmSigner:
    """The NM's private key, bound to one run: its ``run_id`` (random unless given) and the last
    sequence number it signed on each key (see the module docstring). A subclass is another
    signer's role: its ``VERIFIER`` (with the context it signs under)."""

    VERIFIER: type[NmVerifier] = NmVerifier

    def __init__(self, private_key: Ed25519PrivateKey, run_id: bytes | None = None) -> None:
        self._key = private_key
        self.run_id = os.urandom(RUN_ID_LEN) if run_id is None else bytes(run_id)
        if len(self.run_id) != RUN_ID_LEN:
            raise ConfigError(f"a run id has {RUN_ID_LEN} bytes, got {len(self.run_id)}")
        self._last: dict[str, int] = {}
        self._lock = threading.Lock()

    def for_run(self, run_id: bytes) -> "NmSigner":
        """The same key bound to ``run_id`` (an NM recovered from its journal keeps its run's)."""
        return type(self)(self._key, run_id)

    @classmethod
    def generate(cls) -> "NmSigner":
        """A fresh key pair (one per run)."""
        return cls(Ed25519PrivateKey.generate())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "NmSigner":
        try:
            key = serialization.load_pem_private_key(_read(path, f"{cls.VERIFIER.WHO} signing key"), password=None)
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
        return self.VERIFIER(self._key.public_key())

    def sign(self, key_expr: str, body: bytes) -> bytes:
        """The signed envelope of ``body`` for publication on ``key_expr``, with the next sequence
        number of that key (each call signs anew: a re-sent message is a new one to its receiver)."""
        with self._lock:
            seq = max(self._last.get(key_expr, 0) + 1, time.time_ns())
            self._last[key_expr] = seq
        stamp = self.run_id + seq.to_bytes(STAMP_SEQ_LEN, "big")
        return SIGNED_MAGIC + self._key.sign(_signed_bytes(self.VERIFIER.CONTEXT, key_expr, stamp, body)) + stamp + body


class AuthorityVerifier(NmVerifier):
    """An airspace authority's public key, as the NM holds it (``--authority-key``)."""

    CONTEXT = AUTHORITY_CONTEXT
    WHO = "authority"


class AuthoritySigner(NmSigner):
    """An airspace authority's private key, bound to the run of the NM it publishes to
    (:meth:`for_run` with the run id of the NM's envelopes)."""

    VERIFIER = AuthorityVerifier


class StampGuard:
    """What a receiver takes of verified envelopes (module docstring): one signed before
    ``not_before_ns`` less :data:`CLOCK_SKEW_NS` (None: nothing yet) is a ``replay``, one of
    another run than ``run_id`` (None: the first one taken binds it) is ``other_run``, and one
    whose sequence is not above the last taken on its key is a ``replay``."""

    def __init__(self, run_id: bytes | None = None, not_before_ns: int | None = None) -> None:
        self.run_id = run_id
        self.not_before_ns = not_before_ns
        self._last: dict[str, int] = {}

    def check(self, key: str, signed: Signed) -> None:
        """Take ``signed`` (received on ``key``) or raise the ProtocolError that says why not."""
        if self.not_before_ns is None or signed.seq < self.not_before_ns - CLOCK_SKEW_NS:
            raise ProtocolError("replay: signed before this receiver started", code="replay")
        if self.run_id is None:
            self.run_id = signed.run_id
        elif signed.run_id != self.run_id:
            raise ProtocolError(f"other_run: signed for run {signed.run_id.hex()}, this receiver's is "
                                f"{self.run_id.hex()}", code="other_run")
        if signed.seq <= self._last.get(key, 0):
            raise ProtocolError(f"replay: sequence {signed.seq} on {key} not after {self._last[key]}", code="replay")
        self._last[key] = signed.seq
