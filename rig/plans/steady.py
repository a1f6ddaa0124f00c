"""Steady-state detection and averaging over whole revolutions (pure functions on arrays).

Times are device sample times (``t_s`` of the drivers). The runner buffers the samples of a
step and calls these; tests call them on synthetic signals with known answers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from rig.config.plan import SettleCriteria, Tolerance
from rig.values import fitted_slope

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class WindowStats:
    mean: float
    std: float
    n: int


def window_stats(t: ArrayLike, y: ArrayLike, start_s: float, end_s: float) -> WindowStats:
    """Mean and standard deviation (ddof=0) of the samples with ``start_s <= t < end_s``."""
    ta = np.asarray(t, dtype=float)
    ya = np.asarray(y, dtype=float)
    lo = int(np.searchsorted(ta, start_s, side="left"))
    hi = int(np.searchsorted(ta, end_s, side="left"))
    sel = ya[lo:hi]
    if sel.size == 0:
        return WindowStats(math.nan, math.nan, 0)
    return WindowStats(float(sel.mean()), float(sel.std()), int(sel.size))


@dataclass(frozen=True)
class SignalCheck:
    mean: float
    previous_mean: float
    slope_per_s: float
    ok: bool


@dataclass(frozen=True)
class SettleCheck:
    settled: bool
    tob: SignalCheck
    bottom_speed: SignalCheck

    def to_dict(self) -> dict[str, float | bool]:
        return {
            "settled": self.settled,
            "tob_mean_Nm": self.tob.mean,
            "tob_slope_Nm_per_s": self.tob.slope_per_s,
            "bottom_speed_mean_rpm": self.bottom_speed.mean,
            "bottom_speed_slope_rpm_per_s": self.bottom_speed.slope_per_s,
        }


def _check_signal(
    t: np.ndarray, y: np.ndarray, now_s: float, window_s: float, tol: Tolerance
) -> SignalCheck:
    lo_prev = int(np.searchsorted(t, now_s - 2.0 * window_s, side="left"))
    mid = int(np.searchsorted(t, now_s - window_s, side="left"))
    hi = int(np.searchsorted(t, now_s, side="right"))
    last_t, last_y = t[mid:hi], y[mid:hi]
    prev_y = y[lo_prev:mid]
    if last_y.size < 2 or prev_y.size < 1:
        return SignalCheck(math.nan, math.nan, math.nan, False)
    mean = float(last_y.mean())
    prev = float(prev_y.mean())
    slope = fitted_slope(last_t, last_y)
    ok = abs(mean - prev) <= tol.bound(mean) and abs(slope) <= tol.slope_per_s
    return SignalCheck(mean, prev, slope, ok)


def check_settled(
    criteria: SettleCriteria,
    now_s: float,
    tob_t: ArrayLike,
    tob_Nm: ArrayLike,
    speed_t: ArrayLike,
    bottom_rpm: ArrayLike,
) -> SettleCheck:
    """Is the step steady at ``now_s``? Two windows of ``window_s`` back to back: the means
    moved less than the tolerance and the slope over the last window is within bounds, for
    TOB and for the bottom speed."""
    w = criteria.window_s
    tob = _check_signal(
        np.asarray(tob_t, float), np.asarray(tob_Nm, float), now_s, w, criteria.tob
    )
    spd = _check_signal(
        np.asarray(speed_t, float), np.asarray(bottom_rpm, float), now_s, w, criteria.bottom_speed
    )
    return SettleCheck(tob.ok and spd.ok, tob, spd)


def revolution_target(revolutions_at_min_s: float, min_revolutions: int) -> int:
    """How many whole revolutions the averaging window spans: the smallest whole number that
    is at least ``min_revolutions`` and at least the turns made in the first ``min_s``
    seconds (so the window lasts at least ``min_s`` and ends on a whole revolution)."""
    return max(int(min_revolutions), math.ceil(revolutions_at_min_s - 1e-9))


def angle_at(t: ArrayLike, angle_rad: ArrayLike, t_s: float) -> float | None:
    """The angle at ``t_s`` interpolated between samples (None before or after the data)."""
    ta = np.asarray(t, dtype=float)
    if ta.size == 0 or t_s < ta[0] or t_s > ta[-1]:
        return None
    return float(np.interp(t_s, ta, np.asarray(angle_rad, dtype=float)))


def revolution_crossing(
    t: ArrayLike, angle_rad: ArrayLike, angle0_rad: float, revolutions: float
) -> float | None:
    """The first sample time at which the angle has advanced ``revolutions`` turns from
    ``angle0_rad``, or None if it has not yet."""
    ta = np.asarray(t, dtype=float)
    aa = np.asarray(angle_rad, dtype=float) - angle0_rad
    target = revolutions * TWO_PI
    hit = np.flatnonzero(aa >= target - 1e-9)
    if hit.size == 0:
        return None
    return float(ta[hit[0]])


def stick_fraction(
    top_rpm: ArrayLike, bottom_rpm: ArrayLike, speed_fraction: float
) -> float:
    """Fraction of paired samples where the bit (bottom) turns slower than ``speed_fraction``
    of the top speed while the top turns (stick or near-stick)."""
    top = np.asarray(top_rpm, dtype=float)
    bot = np.asarray(bottom_rpm, dtype=float)
    n = min(top.size, bot.size)
    if n == 0:
        return 0.0
    top, bot = top[:n], bot[:n]
    turning = np.abs(top) > 1e-3
    if not turning.any():
        return 0.0
    stuck = turning & (np.abs(bot) < speed_fraction * np.abs(top))
    return float(stuck.sum() / turning.sum())


def ramp_time_s(from_rpm: float, to_rpm: float, ramp_rpm_per_s: float) -> float:
    return abs(to_rpm - from_rpm) / ramp_rpm_per_s
