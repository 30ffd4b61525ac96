"""Type stubs of the Rust extension (checked against the built module by mypy's stubtest)."""

from collections.abc import Iterator
from typing import final

import numpy as np
import numpy.typing as npt

__all__ = [
    "BUILD_PROFILE",
    "FeatureNotFound",
    "Homography",
    "JacobianEstimate",
    "__version__",
    "apply_homography",
    "apply_homography_inverse",
    "broyden_update",
    "cond",
    "estimate_homography",
    "estimate_jacobian",
    "pinv",
    "pinv_cond",
    "singular_values",
]

__version__: str
BUILD_PROFILE: str

class FeatureNotFound(RuntimeError): ...

# ---- linalg: pinv / cond, Jacobian estimation, homographies ----

_Float2D = npt.NDArray[np.float64]
_Float1D = npt.NDArray[np.float64]

def pinv(a: npt.ArrayLike, rtol: float | None = None) -> _Float2D: ...
def cond(a: npt.ArrayLike) -> float: ...
def pinv_cond(a: npt.ArrayLike, rtol: float | None = None) -> tuple[_Float2D, float]: ...
def singular_values(a: npt.ArrayLike) -> _Float1D: ...

@final
class JacobianEstimate:
    @property
    def matrix(self) -> _Float2D: ...
    @property
    def cond(self) -> float: ...
    @property
    def rank(self) -> int: ...
    @property
    def singular_values(self) -> _Float1D: ...
    def __iter__(self) -> Iterator[_Float2D | float | int]: ...
    def __len__(self) -> int: ...
    def __getitem__(self, index: int, /) -> _Float2D | float | int: ...

def estimate_jacobian(ds: npt.ArrayLike, dr: npt.ArrayLike) -> JacobianEstimate: ...
def broyden_update(
    l: npt.ArrayLike, ds: npt.ArrayLike, dr: npt.ArrayLike, alpha: float = 1.0
) -> _Float2D: ...

@final
class Homography:
    @property
    def matrix(self) -> _Float2D: ...
    @property
    def rms_px(self) -> float: ...
    @property
    def max_px(self) -> float: ...
    @property
    def iterations(self) -> int: ...

def estimate_homography(src: npt.ArrayLike, dst: npt.ArrayLike) -> Homography: ...
def apply_homography(h: Homography | npt.ArrayLike, points: npt.ArrayLike) -> _Float2D: ...
def apply_homography_inverse(h: Homography | npt.ArrayLike, points: npt.ArrayLike) -> _Float2D: ...
