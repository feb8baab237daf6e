"""What a real camera can be: the bounds the request schemas and the camera pipeline both enforce.

One source for each bound and its reason, so a request field (422 naming the field) and a stored camera
profile checked at fix time (:func:`app.algorithms.camera.pipeline.camera_spec_problem`, 422 for the
fix) refuse the same values. Units are those of the API fields (µs, px, m/s²).
"""

from __future__ import annotations

#: rolling-shutter row time, µs: phone sensors read a row in ~5–45 µs (docs/physics.md §1); line-scan
#: and slow-scan sensors stay within 0.1–1000 µs. Outside it the value is a unit error (s or ns) or a
#: typo, and the beacon decoder's phase grid (step ≈ row time / 4) would need terabytes.
ROW_TIME_RANGE_US = (0.1, 1000.0)
#: exposure, µs: a rolling shutter exposes at least about one row time (≥ 1 µs) and at most a 1 s
#: night-mode exposure (beyond a few slot times the stripes are washed out anyway).
EXPOSURE_RANGE_US = (1.0, 1e6)
#: focal length over the image side along the same axis (fx / width, fy / height): 0.05 is a 169°
#: field of view (beyond any pinhole lens; fisheye lenses are not pinhole cameras), 100 is a 0.6°
#: telephoto. Phone cameras lie within 0.3–7.
FOCAL_TO_SIDE_RANGE = (0.05, 100.0)
#: largest |coefficient| of the OpenCV distortion model: calibrated phone lenses stay within ±10 for
#: k1–k3 and within a few hundred for the rational and thin-prism terms; beyond it the value is a typo
#: and the undistortion overflows.
MAX_ABS_DISTORTION = 1e4
#: largest |component| of a gravity (accelerometer) vector, m/s²: phone accelerometers saturate at
#: ±16 g ≈ 157 m/s²; the direction is all that is used, so g units or a unit vector are fine too.
MAX_ABS_GRAVITY_M_S2 = 1000.0
