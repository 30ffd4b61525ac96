"""Calibration of the clear imaging planes and homographies (PBVC)."""
