"""The simulated rig: rendered microscopes and a hexapod emulator speaking GCS.

Importing it registers the ``sim://`` hexapod and cameras into :mod:`microvis_rs.io`
(:mod:`.backends`); ``import microvis_rs`` does so.
"""

from . import backends as backends
