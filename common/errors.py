"""Exceptions of atm4d. Each subclasses the built-in it refines, so callers may catch either.

Errors about network input carry a short ``code`` (one of :data:`PROTOCOL_CODES`): the message
counters and the refusal log count by code, never by matching the message's text.

A failing solve is no exception: the solver adapter reports SCIP raising as the ``error``
outcome, and a plan the independent validator refuses becomes one too (it is never passed on).
"""

from __future__ import annotations

#: why a network message was refused; the classes the counters of every process report
PROTOCOL_CODES = (
    "too_large",  # over a size cap
    "empty",  # no bytes
    "undecodable",  # not msgpack, or not bytes
    "not_a_map",  # the top level is not a map
    "bad_version",  # another protocol version
    "bad_key",  # a key expression this end does not take
    "wrong_type",  # a message type this key does not carry (or an unknown type)
    "missing_field",
    "unknown_field",
    "foreign",  # addressed to another UAV
    "bad_array",  # an array's dtype, shape, size or values
    "bad_id",  # a UAV id that is not valid, or ids that repeat
    "wrong_id",  # a body's uav id that is not the id of the key it came on
    "bad_field",  # any other field out of its range or type
    "unsigned",  # an NM message without a signature (agents take signed NM messages only)
    "bad_signature",  # a signature that does not verify with the NM's public key
    "other_run",  # signed with the NM's key for another run (a reused key: an earlier run's message)
    "replay",  # an NM message not newer than the last one taken on its key, or signed before the agent started
    "unregistered",  # a UAV id the NM's registry does not hold
    "rate_limit",  # over a per-id or the global rate limit
    "overload",  # the NM's bounded input queue was full
    "stale",  # a commit older than the version the agent holds
    "wrong_start",  # a committed plan for this UAV that does not start at its own current state
    "wrong_slot",  # a committed plan for this UAV that departs outside its requested window
)


class ConfigError(ValueError):
    """A parameter, scenario or command-line value is invalid; the message names the field."""


class PlanFormatError(ValueError):
    """A plan file does not follow the ``atm4d.plans/1`` schema."""


class RecordFormatError(ValueError):
    """A records file line is not a valid record; the message names the file and line."""


class ProtocolError(ValueError):
    """A network message is malformed, too large or violates the protocol schema.

    ``code`` says which class of refusal it is (:data:`PROTOCOL_CODES`).
    """

    def __init__(self, message: str, code: str = "bad_field") -> None:
        super().__init__(message)
        self.code = code if code in PROTOCOL_CODES else "bad_field"

