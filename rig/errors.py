"""Errors of the application layer. One root, subclasses also inherit the matching builtin."""

from __future__ import annotations


class RigError(Exception):
    """Root of every error the ``rig`` package raises on purpose."""


class Found(str):
    """A description of what was found (printed as is, not as a quoted value)."""

    def __repr__(self) -> str:
        return str(self)


class ConfigError(RigError, ValueError):
    """A configuration file is invalid.

    The message reads ``FILE:LINE: KEY.PATH: expected ..., found ...`` (``FILE: ...`` when
    there is no line, e.g. a file that cannot be read or data that came from no file).
    """

    def __init__(self, file: object, key: str, expected: str, found: object,
                 line: int | None = None) -> None:
        self.file = str(file)
        self.line = line
        self.key = key
        self.expected = expected
        self.found = found
        where = self.file if line is None else f"{self.file}:{line}"
        super().__init__(f"{where}: {key}: expected {expected}, found {found!r}")


class BusError(RigError, OSError):
    """A CAN bus could not be opened or used."""


class RecordingError(RigError, ValueError):
    """A recording is missing, unreadable or not what was expected."""


class SafetyError(RigError, RuntimeError):
    """An interlock or safety rule stopped the run."""
