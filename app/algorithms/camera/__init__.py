"""Camera VLP: LED detection, rolling-shutter beacon decoding, camera positioning (Paper A and ours)."""
