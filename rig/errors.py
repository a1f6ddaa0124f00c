"""Errors of the application layer. One root, subclasses also inherit the matching builtin."""

from __future__ import annotations


class RigError(Exception):
    """Root of every error the ``rig`` package raises on purpose."""


class ConfigError(RigError, ValueError):
    """A configuration file is invalid.

    The message names the file, the key path, what was expected and what was found.
    """

    def __init__(self, file: object, key: str, expected: str, found: object) -> None:
        self.file = str(file)
        self.key = key
        self.expected = expected
        self.found = found
        super().__init__(f"{self.file}: {key}: expected {expected}, found {found!r}")


class BusError(RigError, OSError):
    """A CAN bus could not be opened or used."""


class RecordingError(RigError, ValueError):
    """A recording is missing, unreadable or not what was expected."""


class SafetyError(RigError, RuntimeError):
    """An interlock or safety rule stopped the run."""
