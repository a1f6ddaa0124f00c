"""Errors of ``rig sweep``: user mistakes (one line: flag, expected, found) and store problems."""

from __future__ import annotations

from rig.errors import RigError


class SweepUsageError(RigError, ValueError):
    """A flag has a bad value: ``--omega0: expected LO:HI:N with N >= 1, found '1:2:0'``."""

    def __init__(self, flag: str, expected: str, found: object) -> None:
        self.flag = flag
        self.expected = expected
        self.found = found
        super().__init__(f"{flag}: expected {expected}, found {found!r}")


class StoreError(RigError, OSError):
    """A sweep store is missing, unreadable, of other settings, or may not be replaced."""


class SchedulerError(RigError, ConnectionError):
    """The Dask scheduler cannot be reached or has no workers."""


class BlockError(RigError, RuntimeError):
    """A block of points failed on a worker (the store keeps every block finished before)."""
