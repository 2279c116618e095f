"""Exception hierarchy: every error a user can cause derives from :class:`CarmaError`.

The CLI turns a ``CarmaError`` into one line on stderr and exit code 2; anything else is
a bug and keeps its traceback.
"""

from __future__ import annotations


class CarmaError(Exception):
    """Root of all errors carma raises on purpose (bad input, bad config, bad server)."""


class ConfigError(CarmaError):
    """An invalid configuration value: names the field and the value."""


class DatasetError(CarmaError):
    """A dataset file or folder that is missing, corrupt, hostile or of an unknown layout."""


class UnsafePickleError(DatasetError):
    """A pickle asked to build something other than numpy arrays and plain values."""


class MemoryStoreError(CarmaError):
    """The Memory backend is unreachable, of a newer schema, or was asked for an unknown id."""


class UnknownInstanceError(MemoryStoreError):
    """An instance id that Memory does not hold."""


class ReasonerError(CarmaError):
    """A reasoner backend failed (network, auth, exhausted retries)."""


class VLMResponseError(ReasonerError):
    """A VLM answer that cannot be turned into a grounded triplet; keeps the raw body."""

    def __init__(self, message: str, body: str | None = None) -> None:
        super().__init__(message)
        self.body = body


class PerceptionError(CarmaError):
    """An unreadable video, a wrong-sized depth image, a lost camera."""
