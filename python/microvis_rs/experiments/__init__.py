"""Experiments that reproduce the paper's results, and their reports."""
