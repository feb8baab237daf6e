"""Tracking filters for device streams and trajectories (pure numpy; no I/O)."""
