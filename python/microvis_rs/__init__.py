"""microvis_rs: position a cylindrical micro-part with three microscopes and a PI hexapod.

The numerics (sub-pixel features, pseudo-inverse and condition number, the PI control step,
the loop clock, rendering) live in the Rust extension ``microvis_rs._native`` and are
re-exported here; devices, simulation, servo schemes and experiments are Python subpackages.
"""

from ._native import (
    BUILD_PROFILE,
    FEATURE_NAMES,
    FOCUS_METHODS,
    Ellipse,
    EllipseTracker,
    FeatureNotFound,
    Features,
    FeatureTracker,
    Line,
    SideView,
    Sphere,
    __version__,
    detect_edges,
    fit_ellipse,
    fit_ellipse_points,
    fit_line_points,
    fit_side_view,
    fit_sphere,
    focus_measure,
    measure_features,
)
from .errors import SafetyError

__all__ = [
    "BUILD_PROFILE",
    "FEATURE_NAMES",
    "FOCUS_METHODS",
    "Ellipse",
    "EllipseTracker",
    "FeatureNotFound",
    "FeatureTracker",
    "Features",
    "Line",
    "SafetyError",
    "SideView",
    "Sphere",
    "__version__",
    "detect_edges",
    "fit_ellipse",
    "fit_ellipse_points",
    "fit_line_points",
    "fit_side_view",
    "fit_sphere",
    "focus_measure",
    "measure_features",
]
