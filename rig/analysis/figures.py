"""Figures of ``rig analyze`` (matplotlib, Agg backend, PNG): the TOB curves with their fits
(like the seed's Fig. 5), time histories and spectra per step, the orbits, and the index."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rig.analysis.steps import RAD_S_PER_RPM, StepAnalysis
from rig.analysis.tob_formfree import form_free_characteristic
from rig.analysis.tob_models import TobFit


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def tob_curves_figure(groups: Mapping[str, Sequence[Mapping[str, Any]]],
                      fits: Mapping[str, TobFit | None], constants: Mapping[str, float],
                      path: Path, dpi: int = 90) -> Path:
    """TOB against bottom speed (rpm), one colour per WOB, measured points and fitted curve."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    cmap = plt.get_cmap("viridis")
    keys = list(groups)
    for i, key in enumerate(keys):
        colour = cmap(i / max(1, len(keys) - 1))
        pts = groups[key]
        rpm = np.array([p["bottom_speed_mean_rpm"] for p in pts], dtype=float)
        tob = np.array([p["tob_mean_Nm"] for p in pts], dtype=float)
        err = np.array([p.get("tob_std_Nm") or 0.0 for p in pts], dtype=float)
        wob = np.nanmean([p["wob_mean_N"] for p in pts])
        ax.errorbar(rpm, tob, yerr=err, fmt="o", ms=4, color=colour, capsize=2,
                    label=f"WOB {wob / 1000:.2f} kN")
        fit = fits.get(key)
        if fit is not None and fit.success and np.isfinite(rpm).any():
            grid = np.linspace(0.0, np.nanmax(rpm) * 1.05, 300)
            ax.plot(grid, fit.predict(grid * RAD_S_PER_RPM, wob, constants), "-", color=colour,
                    lw=1.2)
        char = form_free_characteristic(rpm * RAD_S_PER_RPM, tob)
        if char is not None and len(char.speed_rad_s) > 1:
            grid = np.linspace(char.speed_rad_s[0], char.speed_rad_s[-1], 300)
            ax.plot(grid / RAD_S_PER_RPM, char.curve(grid), "--", color=colour, lw=0.9)
    ax.set_xlabel("bottom speed (rpm)")
    ax.set_ylabel("TOB (N m)")
    ax.set_title("TOB characteristic: means per step (bars: std), fitted model (solid), "
                 "form-free (dashed)", fontsize=9)
    ax.grid(alpha=0.3)
    if keys:
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _mark_lines(ax: Any, f_rot: float, n_blades: int, f_max: float) -> None:
    if not f_rot > 0:
        return
    ax.axvline(f_rot, color="tab:red", lw=0.8, ls="--", label="f_rot")
    if n_blades * f_rot <= f_max:
        ax.axvline(n_blades * f_rot, color="tab:purple", lw=0.8, ls=":",
                   label=f"{n_blades} f_rot")


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = 2000
             ) -> tuple[np.ndarray, np.ndarray]:
    """Min/max envelope of a long trace for drawing (keeps the peaks, ~max_points points)."""
    n = y.size
    if n <= max_points:
        return t, y
    m = int(np.ceil(2 * n / max_points))
    k = n // m
    tb = t[: k * m].reshape(k, m)[:, 0]
    yb = y[: k * m].reshape(k, m)
    return np.repeat(tb, 2), np.column_stack([yb.min(axis=1), yb.max(axis=1)]).ravel()


def step_figure(step: StepAnalysis, n_blades: int, path: Path, dpi: int = 90) -> Path:
    """Fz and Mz time histories and Welch spectra of one step, f_rot and n f_rot marked."""
    plt = _plt()
    s = step.signals
    stats = step.stats
    f_rot = float(stats.get("f_rot_Hz") or 0.0)
    fig, axes = plt.subplots(2, 2, figsize=(9, 5))
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.1, top=0.9, wspace=0.25, hspace=0.25)
    t0 = s["t_dyn"][0] if s["t_dyn"].size else 0.0
    for row, (key, spec, label) in enumerate(
            (("fz", step.fz_spectrum, "Fz (N)"), ("mz", step.mz_spectrum, "Mz (N m)"))):
        ax = axes[row, 0]
        ax.plot(*envelope(s["t_dyn"] - t0, s[key]), lw=0.4)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax = axes[row, 1]
        if spec.frequency_Hz.size > 1:
            f_max = min(spec.frequency_Hz[-1], max(3 * n_blades * f_rot, 1.0))
            sel = (spec.frequency_Hz > 0) & (spec.frequency_Hz <= f_max)
            ax.semilogy(spec.frequency_Hz[sel], spec.psd[sel], lw=0.7)
            _mark_lines(ax, f_rot, n_blades, f_max)
            ax.set_xlim(0, f_max)
        ax.set_ylabel(f"PSD {label.split()[0]}")
        ax.grid(alpha=0.3)
    axes[1, 0].set_xlabel("time in window (s)")
    axes[1, 1].set_xlabel("frequency (Hz)")
    axes[0, 1].legend(fontsize=7)
    index = stats.get("regenerative_index_dB")
    idx = f"{index:.1f} dB" if index is not None else "n/a"
    fig.suptitle(f"step {stats['step']}: WOB {(stats.get('wob_mean_N') or 0) / 1000:.2f} kN, "
                 f"{stats.get('bottom_speed_mean_rpm') or 0:.2f} rpm, "
                 f"{n_blades} f_rot index {idx}", fontsize=9)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def orbit_figure(steps: Sequence[StepAnalysis], path: Path, dpi: int = 90,
                 max_steps: int = 12) -> Path:
    """BHA orbits from the eddy probes (centred on each step's mean), a few steps overlaid."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 5))
    chosen = [s for s in steps if s.signals["x"].size > 2]
    if len(chosen) > max_steps:
        idx = np.linspace(0, len(chosen) - 1, max_steps).round().astype(int)
        chosen = [chosen[i] for i in idx]
    for st in chosen:
        x, y = st.signals["x"], st.signals["y"]
        ax.plot((x - x.mean()) * 1e6, (y - y.mean()) * 1e6, lw=0.4,
                label=f"step {st.stats['step']} ({st.stats['whirl_direction']})")
    ax.set_aspect("equal")
    ax.set_xlabel("x - mean (um)")
    ax.set_ylabel("y - mean (um)")
    ax.set_title("BHA orbit (eddy probes)")
    ax.grid(alpha=0.3)
    if chosen:
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def regenerative_figure(steps: Sequence[Mapping[str, Any]], threshold_dB: float, n_blades: int,
                        path: Path, dpi: int = 90) -> Path:
    """Regenerative index per step with the threshold."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3))
    idx = [s["step"] for s in steps]
    fz = [s["regenerative"]["fz"]["index_dB"] for s in steps]
    mz = [s["regenerative"]["mz"]["index_dB"] for s in steps]
    ax.plot(idx, [np.nan if v is None else v for v in fz], "o-", ms=3, label="Fz")
    ax.plot(idx, [np.nan if v is None else v for v in mz], "s-", ms=3, label="Mz")
    ax.axhline(threshold_dB, color="tab:red", ls="--", lw=0.8, label="threshold")
    ax.set_xlabel("step")
    ax.set_ylabel(f"{n_blades} f_rot prominence (dB)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
