"""Exception hierarchy of graspilc.

Every class is also a built-in exception type, so callers that only know Python's
own exceptions (``ValueError``, ``OSError``, ...) still catch them. Messages say what
was expected, what was found, and what to do next.
"""

__all__ = [
    "GraspilcError",
    "DataError",
    "IdentificationError",
    "DesignError",
    "ConfigError",
    "ConvergenceError",
    "HandError",
    "ProtocolError",
    "StoreError",
    "PoolError",
]


class GraspilcError(Exception):
    """Base class of every error raised on purpose by graspilc."""


class DataError(GraspilcError, ValueError):
    """A log or an array does not have the shape, type or content the step needs."""


class IdentificationError(GraspilcError, ValueError):
    """The data cannot identify the requested model (too short, not exciting, ...)."""


class DesignError(GraspilcError, ValueError):
    """The requested Youla design is impossible or unsafe (improper, unstable, ...)."""


class ConfigError(GraspilcError, ValueError):
    """A configuration field is missing, misnamed or out of range."""


class ConvergenceError(GraspilcError, ArithmeticError):
    """A learning law or an analysis cannot do what was asked (e.g. lifted size)."""


class HandError(GraspilcError, RuntimeError):
    """A hand backend failed: a fault, a lost connection, a safety limit."""


class ReflexError(HandError):
    """The board's force reflex stopped a finger: the command asked for too much force."""


class ProtocolError(HandError, ValueError):
    """Bytes on the serial line do not form a valid frame or message."""


class StoreError(GraspilcError, OSError):
    """The experiment store cannot be opened, read or written."""


class PoolError(GraspilcError, RuntimeError):
    """The worker processes or the Dask cluster running a campaign's tasks went away."""
