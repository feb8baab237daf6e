"""Why a pipeline refuses a measurement (the client's input, not a numerical failure).

A measurement that cannot be used with this venue at all — a frame whose aspect ratio is not the camera's,
a power reading for an LED the map does not hold, a sample stream that cannot be despread — is refused by
raising one of these; services turn them into the domain errors of :mod:`app.errors` (422, or 404 for an
unknown LED). A usable measurement that yields no position is *not* an error: the pipeline returns a
no-fix :class:`~app.algorithms.fix.Fix` with the reason.
"""

from __future__ import annotations


class MeasurementRejected(ValueError):
    """The measurement breaks a rule of the venue or of the receiver model (services answer 422)."""


class UnknownLed(MeasurementRejected):
    """The measurement names an LED (by id or beacon) that is not in the venue's map (services answer 404)."""


class MeasurementTooLarge(MeasurementRejected):
    """The measurement exceeds a configured size limit, e.g. an image's pixel count (services answer 413)."""
