"""Exceptions raised by the Python layers (the native ones live in ``_native``)."""


class SafetyError(RuntimeError):
    """A command was refused, or motion was stopped, to keep the rig safe."""
