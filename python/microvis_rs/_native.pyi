"""Type stubs of the Rust extension (checked against the built module by mypy's stubtest)."""

from collections.abc import Sequence
from typing import Any

import numpy.typing as npt

__version__: str
BUILD_PROFILE: str

class FeatureNotFound(RuntimeError): ...

# ---- render: exact pixel-area test images (crates/microvis-py/src/render.rs) ----
# Pixel (r, c) covers [c-0.5, c+0.5] x [r-0.5, r+0.5]. Value before blur:
# outside + (inside - outside) * exact covered area fraction. Blur: Gaussian of blur_sigma px,
# computed as "blur, then integrate over the pixel" (exact to ~1e-4 of the contrast at 1.5 px).
# Then the multiplicative gradient 1 + gx (x - W/2)/W + gy (y - H/2)/H, additive Gaussian noise
# of noise_sigma grey levels (seeded), rounding and clamping to uint8 (bits=8) or uint16 holding
# 0..4095 (bits=12) or 0..65535 (bits=16); float_output=True returns the unrounded float64 values.
# ellipse: (xc, yc, a, b, theta) or an object with those attributes (a < b is normalised).
# rim_irregularity: RMS px of a seeded radial displacement made of harmonics 3..8 of the
# parameter angle (polygonised with >= 4096 vertices). render_shapes paints (value, ellipse or
# n x 2 vertices) entries in order over `background`, with read noise (noise_sigma) and shot
# noise (variance shot_gain * value); the GIL is released while rendering.

def render_ellipse_image(
    width: int,
    height: int,
    ellipse: Any,
    *,
    inside: float = 200.0,
    outside: float = 50.0,
    blur_sigma: float = 1.5,
    noise_sigma: float = 0.0,
    gradient: Sequence[float] | None = ...,
    seed: int = 0,
    bits: int = 8,
    rim_irregularity: float = 0.0,
    float_output: bool = False,
) -> npt.NDArray[Any]: ...
def render_polygon_image(
    width: int,
    height: int,
    vertices: npt.ArrayLike,
    *,
    inside: float = 200.0,
    outside: float = 50.0,
    blur_sigma: float = 1.5,
    noise_sigma: float = 0.0,
    gradient: Sequence[float] | None = ...,
    seed: int = 0,
    bits: int = 8,
    float_output: bool = False,
) -> npt.NDArray[Any]: ...
def render_shapes(
    width: int,
    height: int,
    shapes: Sequence[tuple[float, Any]],
    *,
    background: float,
    blur_sigma: float = 0.0,
    noise_sigma: float = 0.0,
    shot_gain: float = 0.0,
    gradient: Sequence[float] | None = ...,
    seed: int = 0,
    bits: int = 8,
    float_output: bool = False,
) -> npt.NDArray[Any]: ...
