"""Bounds for decoding what the NM takes from the network, per message type.

The general limits of :data:`~atm4d.common.wire.messages.UNPACK_LIMITS` (an 8 MiB payload,
10 000-item lists) let one message of nested empty containers (one byte each) make millions of
Python objects. The NM's inbound types are small and their shapes are fixed by the run's
horizon, so each type gets bounds derived from its *largest valid message* for that horizon:

* ``max_bytes``: the largest valid encoding times :data:`HEADROOM` plus :data:`SLACK_BYTES`,
  checked on the raw payload length before msgpack runs (the key says the type);
* msgpack's own limits (``max_str_len``, ``max_bin_len``, ``max_array_len``, ``max_map_len``,
  ``max_ext_len = 0``) set from the schema: the longest string, array and list of a valid
  message, the largest map plus the optional fields;
* ``max_depth``: the nesting of the schema; a deeper decoded object is refused. Because the
  payload is small, the number of objects msgpack can make, and so the cost of this walk, is
  bounded by ``max_bytes``.

A payload over ``max_bytes`` is refused ``too_large``; anything msgpack refuses, and anything
deeper than the schema, ``undecodable``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import msgpack

from atm4d.common.errors import ProtocolError

#: a valid message may be this many times its largest sample (floats and ints are packed at most
#: 9 bytes each, so the sample already takes the widest encoding of every number)
HEADROOM = 1.25
#: plus this many bytes (field order, an additive optional field of a later protocol revision)
SLACK_BYTES = 1024
#: map entries beyond the largest map of the sample (unknown fields are refused by the codec)
MAP_SLACK = 8


@dataclass(frozen=True)
class TypeBounds:
    """The decoding bounds of one message type (module docstring)."""

    max_bytes: int
    max_str_len: int
    max_bin_len: int
    max_array_len: int
    max_map_len: int
    max_depth: int

    def unpack_limits(self) -> dict[str, Any]:
        """Keyword arguments of ``msgpack.unpackb``."""
        return dict(max_str_len=self.max_str_len, max_bin_len=self.max_bin_len, max_array_len=self.max_array_len,
                    max_map_len=self.max_map_len, max_ext_len=0, strict_map_key=True, raw=False, use_list=True)


def _largest(obj: Any) -> tuple[int, int, int, int, int]:
    """(longest string in bytes, longest bin, longest list, largest map, depth) of a decoded sample."""
    s = b = a = m = 0
    depth = 0
    stack = [(obj, 1)]
    while stack:
        x, d = stack.pop()
        if isinstance(x, dict):
            depth, m = max(depth, d), max(m, len(x))
            for k, v in x.items():
                s = max(s, len(k.encode("utf-8")))
                stack.append((v, d + 1))
        elif isinstance(x, list):
            depth, a = max(depth, d), max(a, len(x))
            stack.extend((v, d + 1) for v in x)
        elif isinstance(x, str):
            s = max(s, len(x.encode("utf-8")))
        elif isinstance(x, bytes):
            b = max(b, len(x))
    return s, b, a, m, depth


def bounds_of(sample: bytes) -> TypeBounds:
    """The bounds of a type whose largest valid encoding is ``sample`` (module docstring)."""
    s, b, a, m, depth = _largest(msgpack.unpackb(sample, raw=False))
    return TypeBounds(max_bytes=math.ceil(len(sample) * HEADROOM) + SLACK_BYTES, max_str_len=s, max_bin_len=b,
                      max_array_len=a, max_map_len=m + MAP_SLACK, max_depth=depth)


@dataclass(frozen=True)
class InboundBounds:
    """The bounds of every message type the NM takes, for one horizon
    (:func:`atm4d.common.wire.codec.inbound_bounds` derives them from the largest valid messages)."""

    horizon_steps: int
    by_type: Mapping[str, TypeBounds]

    def of(self, mtype: str) -> TypeBounds:
        return self.by_type[mtype]


def check_depth(obj: Any, max_depth: int) -> None:
    """Refuse a decoded object nested deeper than ``max_depth`` (iteratively: no recursion limit)."""
    stack = [(obj, 1)]
    while stack:
        x, d = stack.pop()
        if isinstance(x, dict):
            children: Any = x.values()
        elif isinstance(x, list):
            children = x
        else:
            continue
        if d > max_depth:
            raise ProtocolError(f"nested {d} levels deep, the schema allows {max_depth}", code="undecodable")
        stack.extend((v, d + 1) for v in children)
