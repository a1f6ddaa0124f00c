"""Errors of the driver layer (kept apart from ``rig`` so ``drivers`` stays a leaf)."""

from __future__ import annotations


class DriverError(Exception):
    """Root of every error the ``drivers`` package raises on purpose."""


class DriverTimeout(DriverError, TimeoutError):
    """A device did not answer in time."""


class SendError(DriverError, OSError):
    """A frame could not be sent (e.g. the transmit queue stayed full past the retry bound)."""


class LimitError(DriverError, ValueError):
    """A command was outside the configured limits and was refused."""
