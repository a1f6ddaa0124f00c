"""The sweep grid: ``LO:HI:N`` axes and the numbering of its points.

Points are numbered row by row like the stability chart (rows follow v, columns omega0):
``index = i_v * n_omega0 + j_omega0``. The number of a point is what the store records, so
a resumed sweep knows which points are done whatever blocks they were computed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.sweep.errors import SweepUsageError

MAX_POINTS_PER_AXIS = 4000


@dataclass(frozen=True)
class Axis:
    """``n`` points from ``lo`` to ``hi`` (``n == 1``: the single value ``lo == hi``)."""

    lo: float
    hi: float
    n: int

    @property
    def values(self) -> np.ndarray:
        return np.linspace(self.lo, self.hi, self.n)

    @property
    def text(self) -> str:
        return f"{self.lo:g}:{self.hi:g}:{self.n}"

    def as_list(self) -> list[float | int]:
        return [self.lo, self.hi, self.n]


def parse_axis(text: str | None, flag: str, minimum: float | None = None,
               strict_minimum: bool = False) -> Axis:
    """``LO:HI:N`` (or a single number W, meaning W:W:1) -> :class:`Axis`.

    N >= 1 points; LO < HI when N > 1, LO == HI when N == 1. ``minimum`` bounds LO (from
    above when ``strict_minimum``). Anything else raises :class:`SweepUsageError`.
    """
    bound = "" if minimum is None else f", LO {'>' if strict_minimum else '>='} {minimum:g}"
    expected = f"LO:HI:N with N >= 1{bound}"
    if text is None:
        raise SweepUsageError(flag, expected, "nothing (the flag is required)")
    parts = text.split(":")
    if len(parts) == 1:
        parts = [parts[0], parts[0], "1"]
    if len(parts) != 3:
        raise SweepUsageError(flag, expected, text)
    try:
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise SweepUsageError(flag, expected, text) from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or n < 1:
        raise SweepUsageError(flag, expected, text)
    if (n == 1 and lo != hi) or (n > 1 and not lo < hi):
        raise SweepUsageError(flag, f"{expected} (LO < HI, or LO == HI with N == 1)", text)
    if minimum is not None and (lo < minimum or (strict_minimum and lo == minimum)):
        raise SweepUsageError(flag, expected, text)
    if n > MAX_POINTS_PER_AXIS:
        raise SweepUsageError(flag, f"at most {MAX_POINTS_PER_AXIS} points per axis", text)
    return Axis(lo, hi, n)


@dataclass(frozen=True)
class Grid:
    """The (omega0, v) grid of a sweep."""

    omega0: Axis
    v: Axis

    @property
    def size(self) -> int:
        return self.omega0.n * self.v.n

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) = (len(v), len(omega0)), like the stability chart."""
        return (self.v.n, self.omega0.n)

    def point(self, index: int) -> tuple[int, int, float, float]:
        """(i_v, j_omega0, omega0, v) of point ``index``."""
        if not 0 <= index < self.size:
            raise IndexError(f"point {index} outside a grid of {self.size}")
        i, j = divmod(index, self.omega0.n)
        return i, j, float(self.omega0.values[j]), float(self.v.values[i])

    def as_dict(self) -> dict[str, list[float | int]]:
        return {"omega0": self.omega0.as_list(), "v": self.v.as_list()}

    @classmethod
    def from_dict(cls, raw: dict[str, list[float | int]]) -> Grid:
        w, v = raw["omega0"], raw["v"]
        return cls(Axis(float(w[0]), float(w[1]), int(w[2])), Axis(float(v[0]), float(v[1]), int(v[2])))
