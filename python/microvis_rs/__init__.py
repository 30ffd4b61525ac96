"""microvis_rs: position a cylindrical micro-part with three microscopes and a PI hexapod.

The numerics (sub-pixel features, pseudo-inverse and condition number, the PI control step,
the loop clock, rendering) live in the Rust extension ``microvis_rs._native`` and are
re-exported here; devices, simulation, servo schemes and experiments are Python subpackages.
"""

from ._native import (
    BUILD_PROFILE,
    FeatureNotFound,
    IncrementalPI,
    PeriodicThread,
    Tick,
    Ticker,
    __version__,
    render_ellipse_image,
    render_polygon_image,
    render_shapes,
)
from .errors import SafetyError

__all__ = [
    "BUILD_PROFILE",
    "FeatureNotFound",
    "IncrementalPI",
    "PeriodicThread",
    "SafetyError",
    "Tick",
    "Ticker",
    "__version__",
    "render_ellipse_image",
    "render_polygon_image",
    "render_shapes",
]
