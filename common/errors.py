"""Exceptions of atm4d. Each subclasses the built-in it refines, so callers may catch either.

Errors about network input carry a short ``code`` (one of
:data:`atm4d.common.choices.PROTOCOL_CODES`): the message counters and the refusal log count by
code, never by matching the message's text.

A failing solve is no exception: the solver adapter reports SCIP raising as the ``error``
outcome, and a plan the independent validator refuses becomes one too (it is never passed on).
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A parameter, scenario or command-line value is invalid; the message names the field."""


class PlanFormatError(ValueError):
    """A plan file does not follow the ``atm4d.plans/1`` schema."""


class RecordFormatError(ValueError):
    """A records file line is not a valid record; the message names the file and line."""


class ProtocolError(ValueError):
    """A network message is malformed, too large or violates the protocol schema.

    ``code`` says which class of refusal it is (:data:`atm4d.common.choices.PROTOCOL_CODES`;
    the counters take any other as ``bad_field``, :func:`atm4d.common.wire.counters.classify_rejection`).
    """

    def __init__(self, message: str, code: str = "bad_field") -> None:
        super().__init__(message)
        self.code = code

