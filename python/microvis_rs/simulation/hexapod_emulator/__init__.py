"""A PI C-887 hexapod controller emulated over TCP, speaking GCS 2.0 as ``pipython`` expects.

The package, one concern per module:

- :mod:`.config`: :class:`HexapodConfig` (defaults of the paper's M-810 + C-887, each with its
  source), the ``realistic`` and ``fast`` presets, validation and the TOML layout;
- :mod:`.motion`: the platform's dynamics (jerk-limited profiles, the servo's settling);
- :mod:`.errors`: where the platform really arrives (reversal, scale, random, drift, vibration);
- :mod:`.controller`: :class:`HexapodController`, the controller's state and error register;
- :mod:`.commands`: the GCS command table;
- :mod:`.workspace`: travel ranges, the coupled rotation limit, ``TRA?``;
- :mod:`.faults`: communication fault injection;
- :mod:`.server`: :class:`HexapodEmulator` (the TCP server) and ``microvis hexapod-sim``.

Behaviour, and the choices made where PI's documentation is not at hand:

- Axes ``X Y Z`` (mm) and ``U V W`` (deg, about the pivot ``R S T``, applied U then V then W).
  The six axes are one platform: ``SVO`` and ``FRF`` on any of them act on all six; in one ``SVO``
  the last pair wins. ``FRF`` switches the servo on and drives the platform to the zero pose;
  ``#7`` answers busy (0xB0) until it is there, on target, and ``reference_time_s`` has passed.
- Moves (``MOV``, ``MVR``) need the platform referenced and its servo on (else error 5). The whole
  target pose is checked before anything moves: each axis against ``TMN?``/``TMX?`` and the
  rotations jointly (``(U/Umax)^2 + (V/Vmax)^2 + (W/Wmax)^2 <= 1``, a stand-in for the strut-length
  limits); any violation refuses the whole command (error 7). The reached pose is the target rounded
  to the minimum increment (a smaller change does not move the axis at all).
- Motion: see :mod:`.motion`. ``#5`` is true while the profile runs, ``POS?`` is the encoder pose
  (profile and settling), ``ONT?`` turns true once the encoder has stayed within the on-target
  tolerance for the dwell time. :meth:`HexapodEmulator.true_pose` adds the move errors of
  :mod:`.errors` (a long, reversing move sees the paper's repeatability), which the controller
  cannot see (as on the real rig, where only vision sees it). A new move while moving re-plans
  from the current motion (assumption): it goes on without stopping toward a target on or just
  off the current line, slows down to a corner speed first for a sharper turn, and brakes to
  rest first for a target behind (:mod:`.motion`).
- ``HLT``, ``STP`` and ``#24`` brake the platform to rest (the target becomes that pose), abort
  referencing and set error 10. ``SPI`` needs U = V = W = 0 (else error 9); ``VLS`` is refused
  while moving (error 53) or outside (0, ``max_velocity_mm_s``] (error 8).
- :meth:`HexapodEmulator.push` moves the target by hand (the paper's disturbance): the true pose
  changes, ``POS?`` does not. :meth:`HexapodEmulator.pose_sample` is what the simulated cameras
  render from, in this process or, through :mod:`..pose_channel`, in another one.
"""

from .config import KEYS, PIVOT_COORDINATES, PRESETS, HexapodConfig, config_toml
from .controller import HexapodController
from .faults import FaultInjection, FaultSettings
from .motion import MotionModel, motion_law
from .server import LOG_LENGTH, OUTGOING_LIMIT, HexapodEmulator, LogEntry, serve_forever
from .workspace import max_travel

__all__ = [
    "KEYS",
    "LOG_LENGTH",
    "OUTGOING_LIMIT",
    "PIVOT_COORDINATES",
    "PRESETS",
    "FaultInjection",
    "FaultSettings",
    "HexapodConfig",
    "HexapodController",
    "HexapodEmulator",
    "LogEntry",
    "MotionModel",
    "config_toml",
    "max_travel",
    "motion_law",
    "serve_forever",
]
