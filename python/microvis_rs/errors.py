"""Exceptions raised by the Python layers (the native ones live in ``_native``)."""


class SafetyError(RuntimeError):
    """A command was refused, or motion was stopped, to keep the rig safe."""


class FaultLatchedError(SafetyError):
    """The hexapod is in its latched fault state: nothing moves until ``enable()`` is called."""


class ConnectionLostError(SafetyError, ConnectionError):
    """The link to the controller was lost (peer closed, I/O error or a GCS communication timeout)."""


class CannotConnectError(ConnectionError):
    """The device never answered when it was opened (nothing was sent to it)."""


class MotionTimeoutError(SafetyError, TimeoutError):
    """A move did not reach its target in time; the hexapod was halted."""


class CameraError(RuntimeError):
    """A camera backend failed."""


class CameraNotFoundError(CameraError, LookupError):
    """The address names no camera that can be opened."""


class RigConfigError(ValueError):
    """A rig file is invalid; the message starts with the offending key, e.g. ``[safety].max_step_mm``."""


def ends_the_run(exc: BaseException) -> bool:
    """A device or I/O failure (link lost or never made, camera dead, disk full, read-only output,
    a latched hexapod): the whole run stops. An experiment's own failure (not converged, Jacobian
    refused, a move refused by the safety limits) lets the next experiment run."""
    return isinstance(
        exc, OSError | EOFError | CameraError | ConnectionLostError | FaultLatchedError | MotionTimeoutError
    )
