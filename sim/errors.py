"""Errors of the simulation layer (kept apart from ``rig`` so ``sim`` stays a leaf)."""

from __future__ import annotations


class SimError(Exception):
    """Root of every error the ``sim`` package raises on purpose."""


class ConfigError(SimError, ValueError):
    """A model or plant parameter file is invalid: names file, key, expected and found."""

    def __init__(self, file: object, key: str, expected: str, found: object) -> None:
        self.file = str(file)
        self.key = key
        self.expected = expected
        self.found = found
        super().__init__(f"{self.file}: {key}: expected {expected}, found {found!r}")
