"""microvis_rs: position a cylindrical micro-part with three microscopes and a PI hexapod.

The numerics (sub-pixel features, pseudo-inverse and condition number, the PI control step,
the loop clock, rendering) live in the Rust extension ``microvis_rs._native`` and are
re-exported here; devices, simulation, servo schemes and experiments are Python subpackages.
"""

from . import _native

# The simulated rig's sim:// devices register into io (io itself never imports the simulation).
from . import simulation as simulation
from ._native import *  # noqa: F403 (the names of _native.__all__: the stub's one list)
from .errors import SafetyError

__all__ = ["SafetyError"]
__all__ += _native.__all__
