"""Simulators of what receivers see (frames, stereo pairs, photodiode samples) and the papers' rooms."""
