"""Domain errors of the service: one tree, no HTTP in it.

::

    VlpError
     +-- NotFound              an id that does not exist (venue, LED, controller, key …)
     +-- Conflict              a uniqueness or reference rule would break (duplicate beacon …)
     +-- PreconditionFailed    a stale If-Match: someone else changed the resource first
     +-- PreconditionRequired  a write that must carry If-Match came without one
     +-- InvalidInput          well-formed but wrong: an LED outside its venue, a broken CSV …
     +-- PayloadTooLarge       a body or an image over the configured limit
     +-- UnsupportedMediaType  a body in a format the endpoint does not read
     +-- ServiceUnavailable    the database is unreachable, locked or too slow, or the worker is full: retry later
     +-- TooManyRequests       the key spent its request budget for this minute: retry after the window
     +-- ControllerFault       a transmitter controller could not be reached or answered wrongly
          +-- ControllerTimedOut   it did not answer in time
     +-- AuthError
          +-- Unauthenticated  no key, or a key that is unknown or revoked
          +-- Forbidden        a valid key whose role may not do this

The API layer maps each family to one RFC 9457 problem type in exactly one place
(``app/api/problems.py``). Services raise these; algorithms never do (they return
results with ``success``/``reason`` or raise ``ValueError`` for malformed arrays).
"""

from __future__ import annotations

from typing import Any


class VlpError(Exception):
    """Root of every error the service reports to a client on purpose."""

    #: short machine-readable code, also the last path segment of the problem ``type`` URI
    code: str = "vlp-error"
    #: human-readable summary that does not change between occurrences (RFC 9457 ``title``)
    title: str = "Error"

    def __init__(self, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.extra = extra


class NotFound(VlpError):
    """The addressed resource does not exist."""

    code = "not-found"
    title = "Resource not found"


class Conflict(VlpError):
    """The change would violate a uniqueness or reference rule."""

    code = "conflict"
    title = "Conflict with the stored data"


class PreconditionFailed(VlpError):
    """If-Match did not match the current version: the resource changed meanwhile."""

    code = "precondition-failed"
    title = "The resource changed since you read it"


class PreconditionRequired(VlpError):
    """The write replaces a whole map and must say which version it replaces."""

    code = "precondition-required"
    title = "If-Match header required"


class InvalidInput(VlpError):
    """Input that parses but breaks a rule of the domain."""

    code = "invalid-input"
    title = "Invalid input"


class PayloadTooLarge(VlpError):
    """A request body or image above the configured limits."""

    code = "payload-too-large"
    title = "Payload too large"


class UnsupportedMediaType(VlpError):
    """The body's content type is not one this endpoint reads."""

    code = "unsupported-media-type"
    title = "Unsupported media type"


class ServiceUnavailable(VlpError):
    """A transient failure of something the service depends on (the database): the client should retry.

    ``retry_after_s`` (when set) becomes the ``Retry-After`` header; ``reason`` names the kind of fault
    (e.g. ``database-locked``) in the problem body.
    """

    code = "service-unavailable"
    title = "Service temporarily unavailable"

    def __init__(self, detail: str, *, retry_after_s: int | None = None, **extra: Any) -> None:
        super().__init__(detail, **extra)
        self.retry_after_s = retry_after_s


class TooManyRequests(VlpError):
    """The API key has used up its request budget for the current window (a per-key rate limit).

    ``retry_after_s`` (whole seconds until the window ends) becomes the ``Retry-After`` header.
    """

    code = "rate-limited"
    title = "Too many requests for this API key"

    def __init__(self, detail: str, *, retry_after_s: int, **extra: Any) -> None:
        super().__init__(detail, **extra)
        self.retry_after_s = retry_after_s


class ControllerFault(VlpError):
    """A transmitter controller is unreachable or answered with nonsense or a refusal (a bad gateway)."""

    code = "controller-fault"
    title = "The controller could not be reached or answered wrongly"


class ControllerTimedOut(ControllerFault):
    """A transmitter controller did not answer within its timeout, after every retry."""

    code = "controller-timeout"
    title = "The controller did not answer in time"


class AuthError(VlpError):
    """Authentication or authorisation failure."""

    code = "auth-error"
    title = "Not allowed"


class Unauthenticated(AuthError):
    """No API key, or one that is unknown or revoked."""

    code = "unauthenticated"
    title = "Missing or invalid API key"


class Forbidden(AuthError):
    """A valid API key whose role does not allow this operation."""

    code = "forbidden"
    title = "Role not allowed"
