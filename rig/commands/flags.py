"""Checks of command-line flags, done before any file is opened for writing.

Every check raises :class:`FlagError`: one line naming the flag, what was expected and what
was found (exit 2 through ``rig.cli``). Numbers are taken as text so that ``nan``, ``inf`` and
``1e400`` (which float() turns into inf) are refused rather than passed on.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rig.errors import RigError


class FlagError(RigError, ValueError):
    """A flag has a bad value."""

    def __init__(self, flag: str, expected: str, found: object) -> None:
        super().__init__(f"{flag}: expected {expected}, found {found!r}")


def number(
    flag: str,
    text: Any,
    expected: str,
    *,
    minimum: float | None = None,
    strict: bool = False,
) -> float | None:
    """``text`` as a finite float (None stays None); ``minimum``: at least that (more than
    that with ``strict``)."""
    if text is None:
        return None
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise FlagError(flag, expected, text) from None
    if not math.isfinite(value):
        raise FlagError(flag, expected, text)
    if minimum is not None and (value < minimum or (strict and value == minimum)):
        raise FlagError(flag, expected, text)
    return value


def time_window(start: Any, end: Any) -> tuple[float | None, float | None]:
    """``--from``/``--to`` (seconds from the start of a recording): finite, >= 0, in order."""
    lo = number("--from", start, "seconds >= 0 from the start", minimum=0.0)
    hi = number("--to", end, "seconds >= 0 from the start", minimum=0.0)
    if lo is not None and hi is not None and hi < lo:
        raise FlagError("--to", f"a time after --from {lo:g}", end)
    return lo, hi


def suffix(flag: str, path: Any, allowed: Iterable[str], what: str) -> None:
    """The file name's suffix must be one of ``allowed`` (e.g. the one of ``--format``)."""
    allowed = tuple(allowed)
    found = Path(str(path)).suffix.lower()
    if found not in allowed:
        raise FlagError(flag, f"{what} ({' or '.join(allowed)})", str(path))


def rrd_path(path: Any, *, force: bool, inputs: Iterable[Any] = ()) -> Path:
    """An ``--rrd`` output: suffix ``.rrd``, and the output rules of :mod:`rig.output`."""
    from rig.output import check_output

    suffix("--rrd", path, (".rrd",), "a rerun recording file")
    return check_output(path, force=force, inputs=inputs)
