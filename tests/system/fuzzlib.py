"""Seeded generators of random and mutated protocol messages (used by ``tests/system/test_fuzz.py``).

``messages_for(endpoint, n, rng)`` returns ``n`` (key, payload) pairs that the receiving process
must refuse: each candidate (a mutant of a valid message, a random msgpack object or random
bytes) is checked with the same codec and key checks the receiver applies, and one it would
accept is replaced by another candidate. (A *well-formed* forged message is not malformed input
but a rogue or unauthenticated sender: that is what the rogue-agent and secure-mode tests are
for.)
"""

from __future__ import annotations

import math
import random
from typing import Any, Callable

import msgpack
import numpy as np

from atm4d.common.wire import protocol as P
from atm4d.common.errors import ProtocolError
from atm4d.common.params import Params
from atm4d.common.types import SolveStatus, UavPlan

PARAMS = Params().replace(airspace={"edge_m": 60.0})
T = PARAMS.planning.horizon_steps


def _plan(uid: str) -> UavPlan:
    return UavPlan(uid, PARAMS.vehicle, (30.0, 0, 0, 0, 0, 0), (-30.0, 0, 0), np.zeros((T, 3)),
                   np.zeros((T + 1, 6)) + np.array([30.0, 0, 0, 0, 0, 0]), np.linspace(0, 3, T + 1), T)


def corpus(uid: str = "uav1") -> list[bytes]:
    """One valid message of every type (the seeds of the mutations)."""
    plan = _plan(uid)
    return [
        P.encode(P.Request(uid, 1, (30.0, 0, 0, -0.9, 0, 0), (-30.0, 0, 0), index=0, pid=1, sent_s=1.0)),
        P.encode(P.Ack(uid, 2, 1, 0)),
        P.encode(P.Grant(uid, 3, 1, 0, (plan,), 30.0, PARAMS)),
        P.encode(P.Submission(uid, 4, 1, 0, SolveStatus.OPTIMAL, plan.controls_n, plan.mean_states, plan.radii_m, T,
                              0.1, "")),
        P.encode(P.Submission(uid, 5, 1, 0, SolveStatus.INFEASIBLE, message="none")),
        P.encode(P.Commit(6, 1, "delta", (plan,), 1, (0.1,))),
        P.encode(P.Reject(uid, 7, "unsafe", "unsafe: separation", True, 1, 4)),
        P.encode(P.Sync(uid, 8, 0)),
        P.encode(P.Telemetry(uid, 9, 0, 0.0, (30.0, 0, 0, 0, 0, 0), (30.0, 0, 0, 0, 0, 0))),
        P.encode(P.Status(10, "planning", "distributed", 0, 2, 2, 0, 0, 1, uid)),
    ]


# --------------------------------------------------------------------------- random values


def random_value(rng: random.Random, depth: int = 0) -> Any:
    k = rng.randrange(12 if depth < 3 else 8)
    if k == 0:
        return None
    if k == 1:
        return rng.random() < 0.5
    if k == 2:
        return rng.choice([0, 1, -1, 2**31, -(2**63), 2**64 - 1, rng.randrange(-1000, 1000)])
    if k == 3:
        return rng.choice([0.0, -0.0, math.nan, math.inf, -math.inf, 1e308, rng.uniform(-1e6, 1e6)])
    if k == 4:
        return "".join(rng.choice("ab/*$#\u00e9\u4e2d\x00 ") for _ in range(rng.randrange(0, 40)))
    if k == 5:
        return "x" * rng.choice([65, 1025, 5000])
    if k == 6:
        return rng.randbytes(rng.randrange(0, 64))
    if k == 7:
        return rng.choice(["request", "grant", "submission", "commit", "reject", "ack", "sync", "<f8", "|O"])
    if k in (8, 9):
        return [random_value(rng, depth + 1) for _ in range(rng.randrange(0, 6))]
    return {str(random_value(rng, depth + 1))[:16]: random_value(rng, depth + 1) for _ in range(rng.randrange(0, 6))}


def _mutate_structure(rng: random.Random, obj: Any, depth: int = 0) -> Any:
    """Change one thing somewhere inside a decoded message."""
    if isinstance(obj, dict) and obj:
        keys = list(obj)
        op = rng.randrange(5)
        k = rng.choice(keys)
        out = dict(obj)
        if op == 0:
            del out[k]
        elif op == 1:
            out[rng.choice(["extra", "uav_id2", "V", "type ", ""])] = random_value(rng)
        elif op == 2 or depth > 4:
            out[k] = random_value(rng)
        else:
            out[k] = _mutate_structure(rng, out[k], depth + 1)
        return out
    if isinstance(obj, list) and obj:
        out = list(obj)
        op = rng.randrange(4)
        i = rng.randrange(len(out))
        if op == 0:
            del out[i]
        elif op == 1:
            out.append(random_value(rng))
        elif op == 2 or depth > 4:
            out[i] = random_value(rng)
        else:
            out[i] = _mutate_structure(rng, out[i], depth + 1)
        return out
    return random_value(rng)


_SPECIAL = [
    b"\xc1", b"", b"\x80", b"\x90", b"\xdd\xff\xff\xff\xff", b"\xdf\xff\xff\xff\xff", b"\xc6\xff\xff\xff\xff",
    b"\x91" * 5000 + b"\x00", b"\xc7\x01\x05x", b"\x81\x01\x02", b"\x82\xa1v\x01\xa4type\xa7request",
]


def mutate(rng: random.Random, seed: bytes) -> bytes:
    """One mutant of a valid payload (or random bytes / a random object)."""
    op = rng.randrange(11)
    b = bytearray(seed)
    if op == 0:  # bit flips
        for _ in range(rng.randrange(1, 9)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif op == 1:  # overwrite bytes
        for _ in range(rng.randrange(1, 5)):
            b[rng.randrange(len(b))] = rng.randrange(256)
    elif op == 2:  # truncate
        del b[rng.randrange(len(b)):]
    elif op == 3:  # insert garbage
        i = rng.randrange(len(b) + 1)
        b[i:i] = rng.randbytes(rng.randrange(1, 16))
    elif op == 4:  # trailing bytes
        b += rng.randbytes(rng.randrange(1, 8))
    elif op == 5:  # random bytes
        return rng.randbytes(rng.randrange(0, 400))
    elif op == 6:
        return rng.choice(_SPECIAL)
    elif op == 7:  # a random msgpack object
        try:
            return msgpack.packb(random_value(rng), use_bin_type=True)
        except (OverflowError, ValueError, TypeError):
            return b"\xc1"
    else:  # a structural change, re-packed: wrong types, missing/extra fields, bad arrays, bad ids
        obj = msgpack.unpackb(seed, raw=False)
        obj = _mutate_structure(rng, obj)
        try:
            return msgpack.packb(obj, use_bin_type=True)
        except (OverflowError, ValueError, TypeError):
            return b"\xc1"
    return bytes(b)


# --------------------------------------------------------------------------- receivers' checks


def nm_refuses(key: str, payload: bytes) -> bool:
    """What ``NmCore.handle_data`` refuses (dropped as malformed, or refused as wrong_id)."""
    try:
        channel, key_id = P.parse_key(key)
        expected = {"req": "request", "plan": "submission", "sync": "sync"}.get(channel)
        if expected is None:
            return True
        msg = P.decode(payload, expect=expected)
    except ProtocolError:
        return True
    return getattr(msg, "uav_id", key_id) != key_id


def agent_refuses(uav_id: str, key: str, payload: bytes) -> bool:
    """What ``AgentCore._on_message`` drops."""
    try:
        msg = P.decode(payload, expect=("ack", "grant", "reject", "commit"))
        if isinstance(msg, P.Commit):
            return False
        from atm4d.uav_agent.core import msg_channel

        return msg.uav_id != uav_id or P.parse_key(key) != (msg_channel(msg), uav_id)
    except ProtocolError:
        return True


def messages_for(keys: list[str], refuses: Callable[[str, bytes], bool], n: int, rng: random.Random,
                 seeds: list[bytes]) -> tuple[list[tuple[str, bytes]], int]:
    """``n`` refused (key, payload) pairs, and how many accepted candidates were skipped."""
    out: list[tuple[str, bytes]] = []
    skipped = 0
    while len(out) < n:
        key = rng.choice(keys)
        payload = mutate(rng, rng.choice(seeds))
        if refuses(key, payload):
            out.append((key, payload))
        else:
            skipped += 1
    return out, skipped
