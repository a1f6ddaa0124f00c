"""Stick-slip severity from the bottom speed and whirl indicators from the eddy probes.

Conventions (assumptions, documented in ``config/analysis.yaml``): the eddy probes' x and y
form a right-handed frame whose positive rotation (x towards y) is the bit's positive rotation
(positive bottom-encoder speed) times ``orbit_sign``. Whirl is forward when the orbit's centre
line turns the same way as the bit, backward when the opposite way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def moving_average(x: ArrayLike, n: int) -> Array:
    """Centred moving average over ``n`` samples (valid part only; ``n <= 1``: unchanged)."""
    data = np.asarray(x, dtype=float)
    if n <= 1 or data.size < n:
        return data
    kernel = np.full(n, 1.0 / n)
    return np.convolve(data, kernel, mode="valid")


@dataclass(frozen=True, slots=True)
class StickSlip:
    """Stick-slip severity: (max - min) / mean of the (smoothed) bottom speed."""

    severity: float | None
    mean_rad_s: float
    min_rad_s: float
    max_rad_s: float
    stick_slip: bool

    def to_dict(self) -> dict[str, object]:
        return {"severity": self.severity, "mean_rad_s": self.mean_rad_s,
                "min_rad_s": self.min_rad_s, "max_rad_s": self.max_rad_s,
                "stick_slip": self.stick_slip}


def stick_slip_severity(speed_rad_s: ArrayLike, fs_Hz: float, smoothing_s: float,
                        threshold: float) -> StickSlip:
    """Severity of one step; undefined (None) when the mean speed is not positive."""
    raw = np.asarray(speed_rad_s, dtype=float)
    raw = raw[np.isfinite(raw)]
    if raw.size == 0:
        nan = float("nan")
        return StickSlip(None, nan, nan, nan, False)
    n_avg = round(smoothing_s * fs_Hz) if np.isfinite(fs_Hz) else 1
    smooth = moving_average(raw, n_avg)
    mean = float(np.mean(raw))
    lo, hi = float(np.min(smooth)), float(np.max(smooth))
    if not mean > 0:
        return StickSlip(None, mean, lo, hi, False)
    severity = (hi - lo) / mean
    return StickSlip(float(severity), mean, lo, hi, bool(severity >= threshold))


@dataclass(frozen=True, slots=True)
class Whirl:
    """Orbit of the BHA from the eddy probes over one step."""

    centre_x_m: float
    centre_y_m: float
    radius_mean_m: float
    radius_max_m: float
    coherence: float              # |net orbit angle| / total |orbit angle|, 0..1
    orbit_frequency_Hz: float     # net orbit angle / (2 pi duration), sign in the probe frame
    frequency_ratio: float | None  # orbit frequency / bit rotation frequency (signed)
    direction: str                # "forward", "backward" or "none"
    synchronous: bool = False     # forward at f_rot (ratio 1): runout or unbalance, not whirl

    def to_dict(self) -> dict[str, object]:
        return {"centre_x_m": self.centre_x_m, "centre_y_m": self.centre_y_m,
                "radius_mean_m": self.radius_mean_m, "radius_max_m": self.radius_max_m,
                "coherence": self.coherence, "orbit_frequency_Hz": self.orbit_frequency_Hz,
                "frequency_ratio": self.frequency_ratio, "direction": self.direction,
                "synchronous": self.synchronous}


def block_means(x: Array, m: int) -> Array:
    """Means of consecutive blocks of ``m`` samples (the incomplete last block dropped)."""
    if m <= 1:
        return x
    n = x.size // m
    return x[: n * m].reshape(n, m).mean(axis=1)


def whirl_indicators(x_m: ArrayLike, y_m: ArrayLike, fs_Hz: float, bit_speed_rad_s: float,
                     min_radius_m: float, min_coherence: float,
                     orbit_sign: float = 1.0, blocks_per_revolution: int = 32,
                     synchronous_tolerance: float = 0.05) -> Whirl:
    """Orbit radius about the mean centre and the sense of the orbit relative to the bit.

    The orbit angle is followed on block means of 1/``blocks_per_revolution`` of a bit
    revolution (orbits up to half that many times f_rot are followed), so that probe noise,
    which moves the angle more than a slow orbit does between two samples, averages out.
    Coherence = |net orbit angle| / total |orbit angle| on those blocks. A forward orbit at
    f_rot (|ratio - 1| <= ``synchronous_tolerance``) is marked ``synchronous``: the BHA's
    runout or unbalance turning with the bit, rather than whirl.
    """
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    nan = float("nan")
    if x.size < 3:
        return Whirl(nan, nan, nan, nan, 0.0, nan, None, "none")
    cx, cy = float(np.mean(x)), float(np.mean(y))
    radius = np.hypot(x - cx, y - cy)
    f_rot = bit_speed_rad_s / (2 * np.pi)
    m = int(fs_Hz / (blocks_per_revolution * abs(f_rot))) \
        if abs(f_rot) > 0 and np.isfinite(fs_Hz) else 1
    m = max(1, min(m, x.size // 8))
    bx, by = block_means(x, m) - cx, block_means(y, m) - cy
    dtheta = np.angle(np.exp(1j * np.diff(np.arctan2(by, bx))))
    net = float(np.sum(dtheta))
    total = float(np.sum(np.abs(dtheta)))
    coherence = abs(net) / total if total > 0 else 0.0
    duration = (bx.size - 1) * m / fs_Hz if np.isfinite(fs_Hz) else 0.0
    orbit_f = orbit_sign * net / (2 * np.pi * duration) if duration > 0 else 0.0
    ratio = float(orbit_f / f_rot) if abs(f_rot) > 0 else None
    r_mean = float(np.mean(radius))
    direction = "none"
    if r_mean >= min_radius_m and coherence >= min_coherence and abs(f_rot) > 0:
        direction = "forward" if orbit_f * f_rot > 0 else "backward"
    synchronous = direction == "forward" and ratio is not None \
        and abs(ratio - 1.0) <= synchronous_tolerance
    return Whirl(cx, cy, r_mean, float(np.max(radius)), float(coherence), float(orbit_f), ratio,
                 direction, synchronous)
