"""The TOB-against-speed characteristic without an assumed form.

``rig analyze`` fits a named model (``tob_models``: Stribeck-plus-viscous by default), which is
also the form of the simulated rig's cutting-face friction term (``sim.model._kernel_bitrock``):
fitted to the simulated rig, that fit can only find the form it was built with. This module
reports the characteristic as measured instead: the mean TOB at each distinct speed (steps at
the same speed averaged), joined by a shape-preserving piecewise cubic (PCHIP, which adds no
extremum the means do not have), and the features read off it: where the minimum is, how far
the TOB falls from the lowest speed to it and rises from it to the highest speed, and the
shape those give. A feature counts when it exceeds ``FLAT_FRACTION`` of the mean level.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

#: a fall or rise smaller than this fraction of the mean TOB counts as flat
FLAT_FRACTION = 0.01
#: speeds closer than this (relative) are one speed
SAME_SPEED = 1e-6


@dataclass(frozen=True, slots=True)
class FormFreeCharacteristic:
    """Per-speed means of one WOB group and the features of their shape-preserving curve."""

    speed_rad_s: list[float]
    tob_mean_Nm: list[float]
    steps_per_speed: list[int]
    minimum_speed_rad_s: float
    minimum_Nm: float
    fall_Nm: float      # TOB at the lowest speed less the minimum
    rise_Nm: float      # TOB at the highest speed less the minimum
    shape: str          # "falls then rises", "falls", "rises" or "flat"

    def curve(self, speed_rad_s: ArrayLike) -> np.ndarray:
        """The PCHIP through the per-speed means (within their speed range)."""
        from scipy.interpolate import PchipInterpolator

        w = np.asarray(speed_rad_s, dtype=float)
        if len(self.speed_rad_s) < 2:
            return np.full(w.shape, self.tob_mean_Nm[0] if self.tob_mean_Nm else np.nan)
        return np.asarray(PchipInterpolator(self.speed_rad_s, self.tob_mean_Nm,
                                            extrapolate=False)(w))

    def to_dict(self) -> dict[str, object]:
        return {
            "method": "per-speed means, PCHIP", "speed_rad_s": self.speed_rad_s,
            "tob_mean_Nm": self.tob_mean_Nm, "steps_per_speed": self.steps_per_speed,
            "minimum_speed_rad_s": self.minimum_speed_rad_s, "minimum_Nm": self.minimum_Nm,
            "fall_Nm": self.fall_Nm, "rise_Nm": self.rise_Nm, "shape": self.shape,
        }


def form_free_characteristic(speed_rad_s: ArrayLike, tob_Nm: ArrayLike
                             ) -> FormFreeCharacteristic | None:
    """The characteristic of one WOB group (speeds as magnitudes); None without a finite point."""
    w = np.abs(np.asarray(speed_rad_s, dtype=float).ravel())
    t = np.asarray(tob_Nm, dtype=float).ravel()
    keep = np.isfinite(w) & np.isfinite(t)
    w, t = w[keep], t[keep]
    if w.size == 0:
        return None
    order = np.argsort(w, kind="stable")
    w, t = w[order], t[order]
    speeds: list[float] = []
    sums: list[float] = []
    counts: list[int] = []
    for wi, ti in zip(w, t):
        if speeds and wi - speeds[-1] <= SAME_SPEED * max(wi, 1e-12):
            sums[-1] += float(ti)
            counts[-1] += 1
        else:
            speeds.append(float(wi))
            sums.append(float(ti))
            counts.append(1)
    means = [s / c for s, c in zip(sums, counts)]
    i_min = int(np.argmin(means))
    fall = means[0] - means[i_min]
    rise = means[-1] - means[i_min]
    level = FLAT_FRACTION * abs(float(np.mean(means)))
    falls, rises = fall > level, rise > level
    shape = ("falls then rises" if falls and rises else "falls" if falls
             else "rises" if rises else "flat")
    return FormFreeCharacteristic(speeds, means, counts, speeds[i_min], means[i_min], fall,
                                  rise, shape)
