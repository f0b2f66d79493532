"""The strict low-level pieces of the codec: the payload cap and msgpack limits
(:func:`unpack`), the field readers that type-, range- and shape-check every field of a decoded
map (``_int``, ``_float``, ``_vec``, ...), and numpy arrays as ``{"dtype", "shape", "data"}``
maps (:func:`encode_array` / :func:`decode_array`).

Every refusal is a :class:`~atm4d.common.errors.ProtocolError` (a ``ValueError``) with a
``code``; nothing here uses ``assert`` on input. :mod:`atm4d.common.wire.codec` builds the
messages' encoders and decoders from them.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import msgpack
import numpy as np

from atm4d.common.errors import ConfigError, ProtocolError
from atm4d.common.types import MAX_STEP, check_uav_id
from atm4d.common.wire.bounds import TypeBounds, check_depth
from atm4d.common.wire.messages import (ALLOWED_DTYPES, MAX_BIN_LEN, MAX_PAYLOAD_BYTES, MAX_SEQ, MAX_STR_LEN,
                                        PROTOCOL_VERSION, SIGNED_HEAD_LEN, SIGNED_MAGIC, UNPACK_LIMITS)


MAX_CLOCK_STEP = MAX_STEP - 1  # the last step of the airspace clock a message may name


def _packb(obj: Any) -> bytes:
    data = msgpack.packb(obj, use_bin_type=True)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"message of {len(data)} bytes exceeds the {MAX_PAYLOAD_BYTES}-byte cap", code="too_large")
    return data


def unpack(payload: Any, bounds: TypeBounds | None = None) -> dict[str, Any]:
    """Bytes -> the top-level map, with the size cap, msgpack limits and the version check.

    ``bounds``: the tighter bounds of the one type the key carries
    (:mod:`atm4d.common.wire.bounds`): its byte cap before msgpack runs, its msgpack limits and
    its nesting depth; without, the general limits of :data:`UNPACK_LIMITS`."""
    if isinstance(payload, (bytearray, memoryview)):
        payload = bytes(payload)
    if not isinstance(payload, bytes):
        raise ProtocolError(f"payload must be bytes, got {type(payload).__name__}", code="undecodable")
    if payload.startswith(SIGNED_MAGIC):  # an NM-signed envelope: the body, unverified (see signing.py)
        payload = signed_body(payload)
    cap = MAX_PAYLOAD_BYTES if bounds is None else bounds.max_bytes
    if len(payload) > cap:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds the {cap}-byte cap", code="too_large")
    if not payload:
        raise ProtocolError("empty payload", code="empty")
    try:
        obj = msgpack.unpackb(payload, **(UNPACK_LIMITS if bounds is None else bounds.unpack_limits()))
    except (ValueError, msgpack.UnpackException, TypeError, RecursionError) as exc:
        raise ProtocolError(f"undecodable msgpack: {type(exc).__name__}: {str(exc)[:200]}", code="undecodable") from None
    if bounds is not None:
        check_depth(obj, bounds.max_depth)
    if not isinstance(obj, dict):
        raise ProtocolError(f"message must be a map, got {type(obj).__name__}", code="not_a_map")
    v = obj.get("v")
    if v != PROTOCOL_VERSION or isinstance(v, bool):
        raise ProtocolError(f"unsupported protocol version {v!r} (this end speaks {PROTOCOL_VERSION})", code="bad_version")
    if not isinstance(obj.get("type"), str):
        raise ProtocolError("message has no type", code="wrong_type")
    return obj


def signed_body(payload: bytes) -> bytes:
    """The body of an NM-signed envelope, unverified (``common/wire/signing.py`` verifies)."""
    return payload[SIGNED_HEAD_LEN:]


def message_type(payload: bytes) -> str:
    """The ``type`` of a payload (after all the :func:`unpack` checks)."""
    return unpack(payload)["type"]


def _fields(obj: Mapping[str, Any], mtype: str, required: set[str], optional: set[str] = frozenset()) -> None:
    if obj.get("type") != mtype:
        raise ProtocolError(f"expected a {mtype!r} message, got {obj.get('type')!r}", code="wrong_type")
    keys = set(obj) - {"v", "type"}
    missing = required - keys
    if missing:
        raise ProtocolError(f"{mtype}: missing field(s) {sorted(missing)}", code="missing_field")
    unknown = keys - required - optional
    if unknown:
        raise ProtocolError(f"{mtype}: unknown field(s) {sorted(unknown)[:10]}", code="unknown_field")


def _int(obj: Mapping[str, Any], name: str, lo: int = 0, hi: int = MAX_SEQ) -> int:
    x = obj[name]
    if isinstance(x, bool) or not isinstance(x, int) or not lo <= x <= hi:
        raise ProtocolError(f"field {name!r} must be an int in [{lo}, {hi}], got {_short(x)}", code="bad_field")
    return int(x)


def _opt_int(obj: Mapping[str, Any], name: str, lo: int = 0, hi: int = MAX_SEQ) -> int | None:
    if obj.get(name) is None:
        return None
    return _int(obj, name, lo, hi)


def _float(obj: Mapping[str, Any], name: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    x = obj[name]
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or not lo <= x <= hi:
        raise ProtocolError(f"field {name!r} must be a finite number in [{lo}, {hi}], got {_short(x)}", code="bad_field")
    return float(x)


def _bool(obj: Mapping[str, Any], name: str) -> bool:
    x = obj[name]
    if not isinstance(x, bool):
        raise ProtocolError(f"field {name!r} must be a bool, got {_short(x)}", code="bad_field")
    return x


def _str(obj: Mapping[str, Any], name: str, max_len: int = MAX_STR_LEN, choices: tuple[str, ...] | None = None) -> str:
    x = obj[name]
    if not isinstance(x, str) or len(x) > max_len:
        raise ProtocolError(f"field {name!r} must be a string of at most {max_len} characters, got {_short(x)}", code="bad_field")
    if choices is not None and x not in choices:
        raise ProtocolError(f"field {name!r} must be one of {choices}, got {_short(x)}", code="bad_field")
    return x


def _id(obj: Mapping[str, Any], name: str = "uav_id") -> str:
    x = obj[name]
    try:
        return check_uav_id(x)
    except ConfigError as exc:
        raise ProtocolError(f"field {name!r}: {exc}", code="bad_id") from None


def _vec(obj: Mapping[str, Any], name: str, n: int) -> tuple[float, ...]:
    x = obj[name]
    if not isinstance(x, list) or len(x) != n:
        raise ProtocolError(f"field {name!r} must be a list of {n} numbers, got {_short(x)}", code="bad_field")
    out = []
    for v in x:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ProtocolError(f"field {name!r} must hold finite numbers, got {_short(x)}", code="bad_field")
        out.append(float(v))
    return tuple(out)


def _opt_vec(obj: Mapping[str, Any], name: str, n: int) -> tuple[float, ...] | None:
    if obj.get(name) is None:
        return None
    return _vec(obj, name, n)


def _short(x: Any) -> str:
    text = repr(x)
    return text if len(text) <= 80 else text[:77] + "..."


def encode_array(a: np.ndarray) -> dict[str, Any]:
    """A numpy array as ``{"dtype", "shape", "data"}`` (float arrays travel as ``<f8``)."""
    arr = np.asarray(a)
    if arr.dtype.kind == "f":
        arr = arr.astype("<f8", copy=False)
    elif arr.dtype.kind in "iu":
        arr = arr.astype("<i8", copy=False)
    else:
        raise ProtocolError(f"cannot encode an array of dtype {arr.dtype}", code="bad_array")
    return {"dtype": arr.dtype.str, "shape": list(arr.shape), "data": np.ascontiguousarray(arr).tobytes()}


def decode_array(
    obj: Any, what: str, shape: tuple[int | None, ...], *, max_size: int = MAX_BIN_LEN // 8, finite: bool = True
) -> np.ndarray:
    """Inverse of :func:`encode_array`: a writable float64 copy, after every check.

    ``shape`` gives the expected dimensions (``None`` = any length up to the size cap).
    """
    if not isinstance(obj, dict) or set(obj) != {"dtype", "shape", "data"}:
        raise ProtocolError(f"{what}: an array must be a map with dtype, shape and data", code="bad_array")
    dtype, dims, data = obj["dtype"], obj["shape"], obj["data"]
    if not isinstance(dtype, str) or dtype not in ALLOWED_DTYPES:
        raise ProtocolError(f"{what}: dtype {_short(dtype)} not allowed (allowed: {sorted(ALLOWED_DTYPES)})", code="bad_array")
    if not isinstance(dims, list) or len(dims) != len(shape):
        raise ProtocolError(f"{what}: expected {len(shape)} dimensions, got {_short(dims)}", code="bad_array")
    for d, want in zip(dims, shape):
        if isinstance(d, bool) or not isinstance(d, int) or d < 0 or (want is not None and d != want):
            raise ProtocolError(f"{what}: shape {_short(dims)} does not match {shape}", code="bad_array")
    size = math.prod(dims)
    if size > max_size:
        raise ProtocolError(f"{what}: {size} elements exceed the cap of {max_size}", code="too_large")
    if not isinstance(data, bytes):
        raise ProtocolError(f"{what}: data must be bytes", code="bad_array")
    dt = np.dtype(dtype)
    if len(data) != size * dt.itemsize:
        raise ProtocolError(f"{what}: {len(data)} data bytes for shape {dims} of {dtype}", code="bad_array")
    arr = np.frombuffer(data, dtype=dt).reshape(dims).astype(np.float64)  # astype copies: writable
    if finite and not np.all(np.isfinite(arr)):
        raise ProtocolError(f"{what}: non-finite values", code="bad_array")
    return arr
