"""The simulated rig: rendered microscopes and a hexapod emulator speaking GCS."""
