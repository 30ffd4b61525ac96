"""Exceptions raised by the Python layers (the native ones live in ``_native``)."""


class SafetyError(RuntimeError):
    """A command was refused, or motion was stopped, to keep the rig safe."""


class FaultLatchedError(SafetyError):
    """The hexapod is in its latched fault state: nothing moves until ``enable()`` is called."""


class ConnectionLostError(SafetyError, ConnectionError):
    """The link to the controller was lost (peer closed, I/O error or a GCS communication timeout)."""


class MotionTimeoutError(SafetyError, TimeoutError):
    """A move did not reach its target in time; the hexapod was halted."""


class CameraError(RuntimeError):
    """A camera backend failed."""


class CameraNotFoundError(CameraError, LookupError):
    """The address names no camera that can be opened."""


class RigConfigError(ValueError):
    """A rig file is invalid; the message starts with the offending key, e.g. ``[safety].max_step_mm``."""
