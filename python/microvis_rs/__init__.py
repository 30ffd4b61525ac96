"""microvis_rs: position a cylindrical micro-part with three microscopes and a PI hexapod.

The numerics (sub-pixel features, pseudo-inverse and condition number, the PI control step,
the loop clock, rendering) live in the Rust extension ``microvis_rs._native`` and are
re-exported here; devices, simulation, servo schemes and experiments are Python subpackages.
"""

from ._native import (
    BUILD_PROFILE,
    FOCUS_METHODS,
    FeatureNotFound,
    Line,
    SideView,
    __version__,
    fit_line_points,
    fit_side_view,
    focus_measure,
)
from .errors import SafetyError

__all__ = [
    "BUILD_PROFILE",
    "FOCUS_METHODS",
    "FeatureNotFound",
    "Line",
    "SafetyError",
    "SideView",
    "__version__",
    "fit_line_points",
    "fit_side_view",
    "focus_measure",
]
