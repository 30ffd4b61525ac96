"""microvis_rs: position a cylindrical micro-part with three microscopes and a PI hexapod.

The numerics (sub-pixel features, pseudo-inverse and condition number, the PI control step,
the loop clock, rendering) live in the Rust extension ``microvis_rs._native`` and are
re-exported here; devices, simulation, servo schemes and experiments are Python subpackages.
"""

from ._native import (
    BUILD_PROFILE,
    FeatureNotFound,
    Homography,
    JacobianEstimate,
    __version__,
    apply_homography,
    apply_homography_inverse,
    broyden_update,
    cond,
    estimate_homography,
    estimate_jacobian,
    pinv,
    pinv_cond,
    singular_values,
)
from .errors import SafetyError

__all__ = [
    "BUILD_PROFILE",
    "FeatureNotFound",
    "Homography",
    "JacobianEstimate",
    "SafetyError",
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
