"""Exceptions of atm4d. Each subclasses the built-in it refines, so callers may catch either."""


class ConfigError(ValueError):
    """A parameter, scenario or command-line value is invalid; the message names the field."""


class PlanFormatError(ValueError):
    """A plan file does not follow the ``atm4d.plans/1`` schema."""


class ProtocolError(ValueError):
    """A network message is malformed, too large or violates the protocol schema."""


class SolverError(RuntimeError):
    """The solver failed in a way that yields no usable result (crash, internal error)."""


class UnsafePlanError(RuntimeError):
    """A plan returned by the solver failed the independent validator; it is never passed on."""
