"""The project's exception hierarchy.

Every error raised on bad input names what is wrong: the file and line of a malformed log, the key
of a
bad config value, or the offending value itself, so that a user can fix the input without reading
code.
"""

from __future__ import annotations

from pathlib import Path


class AdaptiveSlamError(Exception):
    """Base class of every error this package raises on purpose."""


class InputFormatError(AdaptiveSlamError):
    """A data file does not follow its format; the message names the file and line."""

    def __init__(self, path: str | Path, line: int | None, message: str) -> None:
        self.path = Path(path)
        self.line = line
        self.reason = message
        where = f"{self.path}:{line}" if line is not None else str(self.path)
        super().__init__(f"{where}: {message}")


class ConfigError(AdaptiveSlamError):
    """A configuration key or value is invalid; the message names the key and value."""


class RegistrationError(AdaptiveSlamError):
    """A scan matcher was called with arguments it cannot work with (not a failed match)."""


class OutputError(AdaptiveSlamError):
    """An output location cannot be created or written; the message names the path."""
