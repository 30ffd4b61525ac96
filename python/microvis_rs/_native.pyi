"""Type stubs of the Rust extension (checked against the built module by mypy's stubtest)."""

__version__: str
BUILD_PROFILE: str

class FeatureNotFound(RuntimeError): ...
