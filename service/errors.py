"""Domain errors: what the services say is wrong, in their own words (no HTTP, no CLI flags).

``service.problems`` maps each to one problem+json answer (``InvalidInput`` 422, ``Conflict`` 409); the CLI
prints the message and exits 2. ``field`` is where the fault is (a JSON pointer into the request), if known.
"""

from __future__ import annotations


class DomainError(Exception):
    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field


class InvalidInput(DomainError):
    """Input the schema could not refuse (limits, geometry, names)."""


class Conflict(DomainError):
    """The same idempotency key (upload id, or source + version) with different content."""


class Busy(DomainError):
    """The bounded inference queue is full: try again after ``retry_after_s``."""

    def __init__(self, message: str, retry_after_s: int = 1) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class NotFound(DomainError):
    """The named thing (an upload, its sweep) does not exist."""


class Forbidden(DomainError):
    """The caller may not touch this thing (another vehicle's upload)."""


class StoreFull(DomainError):
    """A bounded store (kept sweeps) is at its limit."""
