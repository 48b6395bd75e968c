"""The project's own errors: every pure module raises these, never a bare exception."""


class HisControlError(Exception):
    """Base class of every error his_control raises on purpose."""


class ConfigError(HisControlError, ValueError):
    """A parameter or a configuration file is refused; the message says which and why."""


class ModelError(HisControlError, ValueError):
    """A model (transfer function, state space) is malformed, improper or unusable."""


class SampleError(HisControlError, ValueError):
    """A sensor sample or a command is not usable (NaN, infinite, out of range, stale)."""


class MessageError(HisControlError, ValueError):
    """A received message is malformed: joint names missing or duplicated, arrays whose
    lengths do not match the names, empty arrays, non-finite values, a wrong frame."""


class SchemaError(HisControlError):
    """A message type's definition or class cannot be found or parsed; the message says
    which."""
