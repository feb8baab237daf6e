"""Beacon formats: encoders of the drive waveform a controller plays, and their codebooks."""
