"""Welch spectra and the prominence of a spectral line (the regenerative-effect index).

A regenerative effect of an n-blade bit shows as a strong line at n times the bit-rotation
frequency f_rot in the WOB (Fz) and TOB (Mz) spectra (seed, Section 3.2). The index of a line
is ``10 log10(peak / floor)`` in dB: the peak is the largest PSD value within
``line_halfwidth_rel * f`` (at least one bin) of the line's frequency f, and the floor is the
median PSD of the band ``f (1 +- floor_band_rel)`` without the peak's neighbourhood
(``max(line_halfwidth_rel * f, 2.5 bins)``, the Hann main lobe). The median ignores the other harmonics of f_rot
that fall inside the band.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.config.analysis import RegenerativeSettings, SpectralSettings

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Spectrum:
    """One-sided power spectral density (units^2 / Hz) from Welch's method."""

    frequency_Hz: Array
    psd: Array
    nperseg: int
    n_segments: int
    resolution_Hz: float


@dataclass(frozen=True, slots=True)
class LineProminence:
    """How much a spectral line at ``frequency_Hz`` stands out of its local floor."""

    frequency_Hz: float
    resolved: bool
    index_dB: float | None
    peak_frequency_Hz: float | None
    peak_psd: float | None
    floor_psd: float | None
    reason: str = ""
    peak_bins: int = 0
    floor_bins: int = 0

    def to_dict(self) -> dict[str, object]:
        return {"frequency_Hz": self.frequency_Hz, "resolved": self.resolved,
                "index_dB": self.index_dB, "peak_frequency_Hz": self.peak_frequency_Hz,
                "peak_psd": self.peak_psd, "floor_psd": self.floor_psd, "reason": self.reason,
                "peak_bins": self.peak_bins, "floor_bins": self.floor_bins}


@lru_cache(maxsize=256)
def noise_index_quantile_dB(dof: int, peak_bins: int, floor_bins: int,
                            false_alarm: float) -> float:
    """The index that noise alone exceeds with probability ``false_alarm``.

    Under white noise each PSD bin scatters like chi2(dof)/dof (dof = 2 x segments); the
    index is the largest of ``peak_bins`` such values over the median of ``floor_bins``.
    Monte Carlo with a fixed seed (200 / false_alarm draws), cached.
    """
    rng = np.random.default_rng(20261214)
    draws = int(min(400_000, max(20_000, 200 / false_alarm)))
    peak = rng.chisquare(dof, size=(draws, max(1, peak_bins))).max(axis=1)
    floor = np.median(rng.chisquare(dof, size=(draws, max(1, floor_bins))), axis=1)
    return float(np.quantile(10 * np.log10(peak / floor), 1 - false_alarm))


def welch_segment_length(n_samples: int, fs_Hz: float, f_rot_Hz: float,
                         settings: SpectralSettings) -> int:
    """Samples per Welch segment: ``segment_revolutions`` revolutions, at least
    ``min_segment_s``, at most the whole record."""
    if f_rot_Hz > 0 and np.isfinite(f_rot_Hz):
        seg_s = max(settings.segment_revolutions / f_rot_Hz, settings.min_segment_s)
    else:
        seg_s = settings.min_segment_s
    return int(max(8, min(n_samples, round(seg_s * fs_Hz))))


def welch_spectrum(x: ArrayLike, fs_Hz: float, f_rot_Hz: float,
                   settings: SpectralSettings) -> Spectrum:
    """Welch PSD of ``x`` sampled at ``fs_Hz``, segments sized from the rotation frequency."""
    from scipy.signal import welch

    data = np.asarray(x, dtype=float)
    data = data[np.isfinite(data)]
    if data.size < 8:
        return Spectrum(np.zeros(0), np.zeros(0), 0, 0, float("nan"))
    nperseg = welch_segment_length(data.size, fs_Hz, f_rot_Hz, settings)
    noverlap = int(settings.overlap * nperseg)
    freq, psd = welch(data, fs=fs_Hz, window=settings.window, nperseg=nperseg,
                      noverlap=noverlap, detrend=settings.detrend, scaling="density")
    step = nperseg - noverlap
    n_segments = 1 + (data.size - nperseg) // step
    keep = freq <= settings.max_frequency_Hz
    return Spectrum(freq[keep], psd[keep], nperseg, int(n_segments), float(fs_Hz / nperseg))


def revolution_spectrum(x: ArrayLike, fs_Hz: float) -> Spectrum:
    """One periodogram over the whole record (boxcar window, mean removed).

    Over a whole number R of revolutions its bins fall on the harmonics of f_rot / R without
    leakage between them: the fallback of the regenerative check for windows too short for
    Welch averaging (the TOB runner averages over whole revolutions, often only 1 or 2).
    """
    from scipy.signal import periodogram

    data = np.asarray(x, dtype=float)
    data = data[np.isfinite(data)]
    if data.size < 8:
        return Spectrum(np.zeros(0), np.zeros(0), 0, 0, float("nan"))
    freq, psd = periodogram(data, fs=fs_Hz, window="boxcar", detrend="constant",
                            scaling="density")
    return Spectrum(freq, psd, int(data.size), 1, float(fs_Hz / data.size))


def line_prominence(spectrum: Spectrum, f_line_Hz: float,
                    settings: RegenerativeSettings,
                    f_rot_Hz: float | None = None, peak_bins: float = 1.0,
                    exclusion_bins: float = 2.5) -> LineProminence:
    """Prominence of the line at ``f_line_Hz`` over the local floor (see the module doc).

    Not resolved (``index_dB`` None) when the spectrum is empty, the band leaves the
    spectrum, the floor has fewer than ``min_floor_bins`` bins, or (with ``f_rot_Hz``) the
    resolution cannot separate f_rot from zero (resolution > f_rot / 2). The peak is searched
    within ``max(line_halfwidth_rel f, peak_bins bins)`` and the floor leaves out
    ``max(line_halfwidth_rel f, exclusion_bins bins)`` (2.5 bins: the Hann main lobe).
    """
    freq, psd = spectrum.frequency_Hz, spectrum.psd
    df = spectrum.resolution_Hz

    def unresolved(reason: str) -> LineProminence:
        return LineProminence(float(f_line_Hz), False, None, None, None, None, reason)

    if freq.size == 0 or not np.isfinite(f_line_Hz) or f_line_Hz <= 0:
        return unresolved("no spectrum or no rotation")
    if f_rot_Hz is not None and df > f_rot_Hz / 2:
        return unresolved(f"resolution {df:.3g} Hz coarser than f_rot/2 = {f_rot_Hz / 2:.3g} Hz")
    band_lo = f_line_Hz * (1 - settings.floor_band_rel)
    band_hi = f_line_Hz * (1 + settings.floor_band_rel)
    if band_hi > freq[-1]:
        return unresolved(f"band up to {band_hi:.3g} Hz beyond the spectrum ({freq[-1]:.3g} Hz)")
    half_peak = max(settings.line_halfwidth_rel * f_line_Hz, peak_bins * df)
    half_excl = max(settings.line_halfwidth_rel * f_line_Hz, exclusion_bins * df)
    near = np.abs(freq - f_line_Hz) <= half_peak
    if not near.any():
        near[np.argmin(np.abs(freq - f_line_Hz))] = True
    floor_bins = (freq >= band_lo) & (freq <= band_hi) & (np.abs(freq - f_line_Hz) > half_excl) \
        & (freq > 0)
    if int(floor_bins.sum()) < settings.min_floor_bins:
        return unresolved(f"{int(floor_bins.sum())} floor bins < {settings.min_floor_bins}")
    i_peak = int(np.flatnonzero(near)[np.argmax(psd[near])])
    peak = float(psd[i_peak])
    floor = float(np.median(psd[floor_bins]))
    if floor <= 0:
        index = float("inf") if peak > 0 else 0.0
    else:
        index = float(10.0 * np.log10(max(peak, 1e-300) / floor))
    return LineProminence(float(f_line_Hz), True, index, float(freq[i_peak]), peak, floor, "",
                          int(near.sum()), int(floor_bins.sum()))


@dataclass(frozen=True, slots=True)
class RegenerativeCheck:
    """The regenerative-effect index of one step: the n f_rot line in Fz and Mz."""

    n_blades: int
    f_rot_Hz: float
    fz: LineProminence
    mz: LineProminence
    fz_at_f_rot: LineProminence
    mz_at_f_rot: LineProminence
    index_dB: float | None          # max over Fz and Mz of the n f_rot index
    flagged: bool
    index_sd_dB: float | None = None  # spread of one peak's estimate: 4.34 / sqrt(segments)
    method: str = "welch"             # "welch", or "harmonic" (one periodogram, whole turns)
    threshold_dB: float | None = None  # what the index had to exceed (config or noise level)

    def to_dict(self) -> dict[str, object]:
        return {"n_blades": self.n_blades, "f_rot_Hz": self.f_rot_Hz,
                "line_Hz": self.n_blades * self.f_rot_Hz, "index_dB": self.index_dB,
                "index_sd_dB": self.index_sd_dB, "flagged": self.flagged,
                "threshold_dB": self.threshold_dB, "method": self.method, "fz": self.fz.to_dict(), "mz": self.mz.to_dict(),
                "fz_at_f_rot": self.fz_at_f_rot.to_dict(),
                "mz_at_f_rot": self.mz_at_f_rot.to_dict()}


def regenerative_check(fz_spectrum: Spectrum, mz_spectrum: Spectrum, f_rot_Hz: float,
                       n_blades: int, settings: RegenerativeSettings,
                       harmonic: bool = False) -> RegenerativeCheck:
    """Index of the n f_rot line in both spectra (and of the f_rot line, for comparison).

    ``harmonic``: the spectra are :func:`revolution_spectrum` periodograms over whole
    revolutions; the line is its own bin (no Hann lobe) and the floor is the median of the
    other bins of the band (at least ``min_floor_bins`` - 2 of them; with one revolution the
    harmonics 3, 4, 6 and 7 of a 5-blade bit).
    """
    line = n_blades * f_rot_Hz
    if harmonic:
        h = replace(settings, min_floor_bins=max(2, settings.min_floor_bins - 2))
        kw = {"peak_bins": 0.5, "exclusion_bins": 0.5}
        fz = line_prominence(fz_spectrum, line, h, None, **kw)
        mz = line_prominence(mz_spectrum, line, h, None, **kw)
        wide = replace(h, floor_band_rel=max(settings.floor_band_rel, 0.9), min_floor_bins=2)
        fz1 = line_prominence(fz_spectrum, f_rot_Hz, wide, None, **kw)
        mz1 = line_prominence(mz_spectrum, f_rot_Hz, wide, None, **kw)
    else:
        fz = line_prominence(fz_spectrum, line, settings, f_rot_Hz)
        mz = line_prominence(mz_spectrum, line, settings, f_rot_Hz)
        # the f_rot line has few bins around it: its floor band is f_rot (1 +- 0.9), 2 bins
        wide = replace(settings, floor_band_rel=max(settings.floor_band_rel, 0.9),
                       min_floor_bins=2)
        fz1 = line_prominence(fz_spectrum, f_rot_Hz, wide, f_rot_Hz)
        mz1 = line_prominence(mz_spectrum, f_rot_Hz, wide, f_rot_Hz)
    values = [p.index_dB for p in (fz, mz) if p.index_dB is not None]
    index = max(values) if values else None
    # a Welch PSD value averaged over K segments scatters like chi2(2K)/2K: about
    # 10 log10(e) / sqrt(K) dB (the floor, a median over many bins, much less)
    segments = max(1, min(fz_spectrum.n_segments or 1, mz_spectrum.n_segments or 1))
    sd = 10.0 * np.log10(np.e) / np.sqrt(segments) if index is not None else None
    # flagged: above the configured threshold and above what noise alone reaches with
    # probability false_alarm for this estimate (few segments scatter a lot)
    flagged = False
    used = []
    for p, spec in ((fz, fz_spectrum), (mz, mz_spectrum)):
        if p.index_dB is None:
            continue
        limit = settings.threshold_dB
        if settings.false_alarm > 0:
            # 50 % overlapping Hann segments: about 2K / 1.06 degrees of freedom (Welch 1967)
            dof = max(2, round(2 * max(1, spec.n_segments) / 1.06))
            limit = max(limit, noise_index_quantile_dB(dof, p.peak_bins, p.floor_bins,
                                                       settings.false_alarm))
        used.append(limit)
        flagged |= p.index_dB > limit
    return RegenerativeCheck(n_blades, float(f_rot_Hz), fz, mz, fz1, mz1, index, flagged,
                             float(sd) if sd is not None else None,
                             "harmonic" if harmonic else "welch",
                             max(used) if used else None)
