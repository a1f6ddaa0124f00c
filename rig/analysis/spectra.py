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

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.analysis.config import RegenerativeSettings, SpectralSettings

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

    def to_dict(self) -> dict[str, object]:
        return {"frequency_Hz": self.frequency_Hz, "resolved": self.resolved,
                "index_dB": self.index_dB, "peak_frequency_Hz": self.peak_frequency_Hz,
                "peak_psd": self.peak_psd, "floor_psd": self.floor_psd, "reason": self.reason}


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


def line_prominence(spectrum: Spectrum, f_line_Hz: float,
                    settings: RegenerativeSettings,
                    f_rot_Hz: float | None = None) -> LineProminence:
    """Prominence of the line at ``f_line_Hz`` over the local floor (see the module doc).

    Not resolved (``index_dB`` None) when the spectrum is empty, the band leaves the
    spectrum, the floor has fewer than ``min_floor_bins`` bins, or (with ``f_rot_Hz``) the
    resolution cannot separate f_rot from zero (resolution > f_rot / 2).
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
    half_peak = max(settings.line_halfwidth_rel * f_line_Hz, df)
    half_excl = max(settings.line_halfwidth_rel * f_line_Hz, 2.5 * df)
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
    return LineProminence(float(f_line_Hz), True, index, float(freq[i_peak]), peak, floor)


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

    def to_dict(self) -> dict[str, object]:
        return {"n_blades": self.n_blades, "f_rot_Hz": self.f_rot_Hz,
                "line_Hz": self.n_blades * self.f_rot_Hz, "index_dB": self.index_dB,
                "index_sd_dB": self.index_sd_dB, "flagged": self.flagged, "fz": self.fz.to_dict(), "mz": self.mz.to_dict(),
                "fz_at_f_rot": self.fz_at_f_rot.to_dict(),
                "mz_at_f_rot": self.mz_at_f_rot.to_dict()}


def regenerative_check(fz_spectrum: Spectrum, mz_spectrum: Spectrum, f_rot_Hz: float,
                       n_blades: int, settings: RegenerativeSettings) -> RegenerativeCheck:
    """Index of the n f_rot line in both spectra (and of the f_rot line, for comparison)."""
    line = n_blades * f_rot_Hz
    fz = line_prominence(fz_spectrum, line, settings, f_rot_Hz)
    mz = line_prominence(mz_spectrum, line, settings, f_rot_Hz)
    # the f_rot line has few bins around it: its floor band is f_rot (1 +- 0.9), 2 bins at least
    wide = replace(settings, floor_band_rel=max(settings.floor_band_rel, 0.9), min_floor_bins=2)
    fz1 = line_prominence(fz_spectrum, f_rot_Hz, wide, f_rot_Hz)
    mz1 = line_prominence(mz_spectrum, f_rot_Hz, wide, f_rot_Hz)
    values = [p.index_dB for p in (fz, mz) if p.index_dB is not None]
    index = max(values) if values else None
    # a Welch PSD value averaged over K segments scatters like chi2(2K)/2K: about
    # 10 log10(e) / sqrt(K) dB (the floor, a median over many bins, much less)
    segments = max(1, min(fz_spectrum.n_segments or 1, mz_spectrum.n_segments or 1))
    sd = 10.0 * np.log10(np.e) / np.sqrt(segments) if index is not None else None
    return RegenerativeCheck(n_blades, float(f_rot_Hz), fz, mz, fz1, mz1, index,
                             index is not None and index > settings.threshold_dB,
                             float(sd) if sd is not None else None)
