"""Backends by address scheme: the cameras and the hexapod each keep one (``sim://`` is registered
by the simulated rig this way, a lab's own scheme likewise)."""

from typing import Generic, TypeVar

Backend = TypeVar("Backend")


class SchemeRegistry(Generic[Backend]):
    """``SCHEME://...`` addresses to the backend that opens them, in registration order."""

    def __init__(self) -> None:
        self._backends: dict[str, Backend] = {}

    def register(self, scheme: str, backend: Backend) -> None:
        """A second registration of a scheme replaces the first."""
        if not (isinstance(scheme, str) and scheme.isidentifier()):
            raise ValueError(f"scheme: expected a name such as 'sim', got {scheme!r}")
        self._backends[scheme] = backend

    def __contains__(self, scheme: object) -> bool:
        return scheme in self._backends

    def __getitem__(self, scheme: str) -> Backend:
        return self._backends[scheme]

    def get(self, scheme: str) -> Backend | None:
        return self._backends.get(scheme)

    def all(self) -> dict[str, Backend]:
        return dict(self._backends)
