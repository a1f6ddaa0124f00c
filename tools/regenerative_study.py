#!/usr/bin/env python3
"""The regenerative-effect study: uniform blades against the rig's uneven spacing.

Writes ``docs/regenerative-study.md`` and its figures under ``docs/figures/`` from numbers
measured here, in two parts:

1. the simulated rig (``sim.rig``, rigid shaft as in the TOB experiment) drilling at two WOB
   stacks and three speeds with three bits: 5 uniform blades (72 deg each), the rig's uneven
   spacing (``config/sim.yaml``) and a strongly uneven hypothetical bit. Each session is
   recorded to MCAP by the project's recorder and analysed by ``rig analyze``'s library
   (``rig.analysis``): the regenerative index is the prominence of the 5 f_rot line in the
   WOB (Fz) and TOB (Mz) spectra;
2. the drill-string model (``sim.model``, the seed's Table 1 parameters with 5 blades): the
   stability charts of the three bits (``sim.model.stability``, drawn with ``rig stability``'s
   chart function, uniform boundaries overlaid), and time simulations at the seed's three
   chart points with a small random hook load, analysed with the same index.

Run from the repository root (about 3 minutes on 2 cores)::

    .venv/bin/python tools/regenerative_study.py

Options: ``--doc PATH`` (default docs/regenerative-study.md), ``--figures DIR`` (default
docs/figures), ``--work DIR`` (recordings; default a temporary folder), ``--quick`` (shorter
windows and a coarser chart, for a smoke test; the doc then says so).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

UNIFORM_DEG = [72.0] * 5
STRONG_DEG = [50.0, 95.0, 60.0, 85.0, 70.0]   # hypothetical, for contrast (sum 360)
SEED_POINTS = ((7.336, 0.6417), (9.170, 1.401), (2.934, 1.099))


@dataclass
class Bit:
    key: str
    label: str
    blades_deg: list[float]


@dataclass
class StudySettings:
    stacks: tuple[int, ...] = (4, 8)
    speeds_rpm: tuple[float, ...] = (8.0, 20.0, 54.0)
    settle_s: float = 20.0
    window_s: float = 40.0
    chart_omega0: tuple[float, float, int] = (0.5, 12.0, 116)
    chart_v: tuple[float, float, int] = (0.0, 2.0, 101)
    model_duration: float = 800.0       # dimensionless time per model run
    model_discard: float = 200.0
    model_sample_dt: float = 0.025
    model_noise: float = 0.02           # relative std of the random hook load per sample
    decay_rpm: float = 8.0
    decay_disks: int = 4
    decay_s: float = 300.0
    decay_revs_per_window: float = 5.0
    quick: bool = False


@dataclass
class BitResult:
    bit: Bit
    recording: str = ""
    wall_s: float = 0.0
    steps: list[dict[str, Any]] = field(default_factory=list)
    spectra: dict[int, tuple[Any, Any]] = field(default_factory=dict)


# ---------------------------------------------------------------------- part 1: the sim rig
def sim_rig_part(bits: Sequence[Bit], settings: StudySettings, work: Path) -> list[BitResult]:
    from rig.analysis.report import analyze_recording
    from rig.run.constant_speed import record_constant_speed_steps

    results = []
    for bit in bits:
        path = work / f"regen-{bit.key}.mcap"
        wall = record_constant_speed_steps(path, bit.blades_deg, settings.stacks,
                                           settings.speeds_rpm, settings.settle_s,
                                           settings.window_s, label=bit.key)
        report = analyze_recording(path, figures=False)
        res = BitResult(bit, str(path), wall, report.steps)
        for a in report.step_analyses:
            res.spectra[a.stats["step"]] = (a.fz_spectrum, a.mz_spectrum)
        if report.regenerative["n_blades"] != 5:
            raise RuntimeError(f"{path}: expected 5 blades, analysis found "
                               f"{report.regenerative}")
        results.append(res)
        print(f"sim rig, {bit.label}: {len(report.steps)} steps, max index "
              f"{report.regenerative['max_index']:.1f} dB, flagged "
              f"{report.regenerative['steps_flagged']} ({wall:.0f} s)", file=sys.stderr)
    return results


def decay_part(bits: Sequence[Bit], work: Path, rpm: float, n_disks: int, duration_s: float,
               revs_per_window: float) -> dict[str, list[tuple[float, float | None]]]:
    """One long step from rest: the index in consecutive windows of ``revs_per_window``
    revolutions, against the revolutions since the speed command (does the line decay?)."""
    from rig.analysis.report import load_channels
    from rig.analysis.steps import StepWindow, analyze_step
    from rig.config.analysis import load_analysis_config
    from rig.run.constant_speed import record_constant_speed_steps

    config = load_analysis_config()
    out = {}
    for bit in bits:
        path = work / f"regen-decay-{bit.key}.mcap"
        record_constant_speed_steps(path, bit.blades_deg, [n_disks], [rpm], settle_s=0.0,
                                    window_s=duration_s, label=bit.key)
        channels, geometry, windows = load_channels(path)
        (whole,) = windows
        period = 60.0 / rpm
        length = revs_per_window * period
        points = []
        start = whole.start_s
        while start + length <= whole.end_s + 1e-9:
            step = analyze_step(StepWindow(len(points), start, start + length, "sliding"),
                                channels, geometry.n_blades, config)
            mid_rev = (start + length / 2 - whole.start_s) / period
            points.append((mid_rev, step.stats["regenerative_index_dB"]))
            start += length
        out[bit.key] = points
        print(f"decay, {bit.label}: " + ", ".join(_f(p[1]) for p in points), file=sys.stderr)
    return out


# -------------------------------------------------------------------- part 2: the model
def model_chart(bit: Bit, settings: StudySettings) -> Any:
    from rig.config.model import load_model
    from sim.model.stability import stability_chart

    physical = load_model().with_blades(bit.blades_deg)
    w = np.linspace(*settings.chart_omega0)
    v = np.linspace(*settings.chart_v)
    return physical, stability_chart(physical.dimensionless(), w, v, workers=2)


def model_time_runs(bit: Bit, settings: StudySettings, seed: int = 0) -> list[dict[str, Any]]:
    """Noise-driven simulations at the seed's points (``sim.model.forcing``: the static WOB
    kept, a random hook load around it): index of the 5 f_rot line in the depth of cut (the
    cutting WOB and TOB are proportional to it) and in the bit speed."""
    from rig.analysis.spectra import regenerative_check, welch_spectrum
    from rig.config.analysis import RegenerativeSettings, SpectralSettings
    from rig.config.model import load_model
    from sim.model.forcing import noise_driven_run
    from sim.model.stability import rightmost_roots

    model = load_model().with_blades(bit.blades_deg).dimensionless()
    spectral = SpectralSettings(segment_revolutions=16, overlap=0.5, min_segment_s=20.0,
                                max_frequency_Hz=1e9)
    regen = RegenerativeSettings()
    out = []
    for omega0, v in SEED_POINTS:
        run = noise_driven_run(model, omega0, v, settings.model_duration,
                               discard=settings.model_discard, sample_dt=settings.model_sample_dt,
                               noise=settings.model_noise, seed=seed)
        f_rot = omega0 / (2 * math.pi)
        fs = 1 / run.sample_dt
        d_spec = welch_spectrum(run.depth, fs, f_rot, spectral)
        w_spec = welch_spectrum(run.speed, fs, f_rot, spectral)
        check = regenerative_check(d_spec, w_spec, f_rot, 5, regen)
        root = rightmost_roots(model, omega0, v, n_roots=2)[0]
        out.append({"omega0": omega0, "v": v, "abscissa": root.re, "root_im": root.im,
                    "index_depth_dB": check.fz.index_dB, "index_speed_dB": check.mz.index_dB,
                    "index_dB": check.index_dB, "stick_fraction": run.stick_fraction,
                    "off_bottom_fraction": run.off_bottom_fraction,
                    "load_ratio": float(run.load.mean() / run.static_load),
                    "depth_ratio": float(run.depth.mean() / model.steady_depth_of_cut(v)),
                    "depth_std": float(np.std(run.depth)),
                    "spectrum": d_spec, "f_rot": f_rot})
    return out


#: omega0 values at which the torsional limit is compared between the bits
LIMIT_OMEGA0 = (0.5, 1.0, 2.0, 2.934, 5.0, 7.336, 9.17, 12.0, 20.0)


def torsional_limits(bits: Sequence[Bit]) -> list[dict[str, Any]]:
    """The torsional mode's stability limit v_c(omega0) of each bit (``dsub.torsional_limit``)
    and what sets it: the share of v_c carried by the spacing-independent term psi Re(B/A) of
    v(w) = B/S + psi B/A, and how much the blade sum S differs from the uniform bit's there."""
    from rig.config.model import load_model
    from sim.model.dsub import blade_sum, torsional_limit

    base = load_model()
    models = {b.key: base.with_blades(b.blades_deg).dimensionless() for b in bits}
    uniform = models[bits[0].key]
    rows = []
    for omega0 in LIMIT_OMEGA0:
        w_u, v_u = torsional_limit(uniform, omega0)
        lam = 1j * w_u
        a = lam * lam + 2 * uniform.zeta * uniform.beta * lam + uniform.beta ** 2
        b = lam * lam + 2 * uniform.kappa * lam + 1
        s_u = blade_sum(uniform, w_u / omega0)
        row: dict[str, Any] = {"omega0": omega0, "omega": w_u, "v": {},
                               "share": float((uniform.psi * b / a).real / v_u),
                               "w_tau": w_u * max(uniform.blade_angles_rad) / omega0,
                               "s_diff": {}}
        for bit in bits:
            row["v"][bit.key] = torsional_limit(models[bit.key], omega0)[1]
            row["s_diff"][bit.key] = abs(blade_sum(models[bit.key], w_u / omega0) / s_u - 1)
        rows.append(row)
    return rows


# ------------------------------------------------------------------------------ figures
def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_sim_rig_spectra(results: Sequence[BitResult], step: int, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(8.5, 3.2), dpi=80)
    s0 = results[0].steps[step]
    f_rot = s0["f_rot_Hz"]
    for res in results:
        fz, mz = res.spectra[step]
        for ax, spec in zip(axes, (fz, mz)):
            sel = (spec.frequency_Hz > 0) & (spec.frequency_Hz <= 12 * f_rot)
            ax.semilogy(spec.frequency_Hz[sel], spec.psd[sel], lw=0.9, label=res.bit.label)
    for ax, name in zip(axes, ("Fz (WOB), N^2/Hz", "Mz (TOB), (N m)^2/Hz")):
        ax.axvline(f_rot, color="tab:red", ls="--", lw=0.7)
        ax.axvline(5 * f_rot, color="tab:purple", ls=":", lw=0.9)
        ax.set_xlabel("frequency (Hz)")
        ax.set_title(f"PSD {name}", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"simulated rig, WOB {s0['wob_mean_N'] / 1000:.2f} kN, "
                 f"{s0['bottom_speed_mean_rpm']:.0f} rpm: f_rot (dashed), 5 f_rot (dotted)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def figure_sim_rig_index(results: Sequence[BitResult], threshold: float, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 3.0), dpi=80)
    n = len(results[0].steps)
    width = 0.8 / len(results)
    for i, res in enumerate(results):
        vals = [s["regenerative_index_dB"] if s["regenerative_index_dB"] is not None
                else np.nan for s in res.steps]
        ax.bar(np.arange(n) + (i - (len(results) - 1) / 2) * width, vals, width,
               label=res.bit.label)
    ax.axhline(threshold, color="tab:red", ls="--", lw=0.8, label="threshold")
    labels = [f"{s['wob_mean_N'] / 1000:.2f} kN\n{s['bottom_speed_mean_rpm']:.0f} rpm"
              for s in results[0].steps]
    ax.set_xticks(np.arange(n), labels, fontsize=7)
    ax.set_ylabel("5 f_rot index (dB)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def figure_decay(decay: dict[str, list[tuple[float, float | None]]], bits: Sequence[Bit],
                 threshold: float, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 3.0), dpi=80)
    for bit in bits:
        pts = decay.get(bit.key, [])
        ax.plot([p[0] for p in pts], [np.nan if p[1] is None else p[1] for p in pts], "o-",
                ms=3, label=bit.label)
    ax.axhline(threshold, color="tab:red", ls="--", lw=0.8, label="threshold")
    ax.set_xlabel("revolutions since the speed command (window centre)")
    ax.set_ylabel("5 f_rot index (dB)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def figure_model_spectra(runs: dict[str, list[dict[str, Any]]], bits: Sequence[Bit],
                         point: int, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 3.0), dpi=80)
    for bit in bits:
        r = runs[bit.key][point]
        spec = r["spectrum"]
        sel = (spec.frequency_Hz > 0) & (spec.frequency_Hz <= 8 * r["f_rot"])
        ax.semilogy(spec.frequency_Hz[sel] / r["f_rot"], spec.psd[sel], lw=0.8, label=bit.label)
    ax.axvline(5, color="tab:purple", ls=":", lw=0.9)
    r = runs[bits[0].key][point]
    ax.set_xlabel("frequency / f_rot")
    ax.set_ylabel("PSD of the depth of cut")
    ax.set_title(f"model, (omega0, v) = ({r['omega0']}, {r['v']}), random hook load",
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ------------------------------------------------------------------------------ the doc
def _f(value: Any, spec: str = ".1f") -> str:
    return "n/a" if value is None else format(value, spec)


def findings(settings: StudySettings, bits: Sequence[Bit], rig_results: Sequence[BitResult],
             decay: dict[str, list[tuple[float, float | None]]],
             charts: dict[str, tuple[Any, Any]], runs: dict[str, list[dict[str, Any]]],
             limits: list[dict[str, Any]], threshold: float) -> list[str]:
    """The measured headline numbers, as sentences."""
    out = ["## Findings (measured by this run)", ""]
    for r in rig_results:
        idx = [s["regenerative_index_dB"] for s in r.steps
               if s["regenerative_index_dB"] is not None]
        flagged = [f"{s['wob_mean_N'] / 1000:.2f} kN / {s['bottom_speed_mean_rpm']:.0f} rpm"
                   for s in r.steps if s["regenerative_flagged"]]
        out.append(f"- Simulated rig, {r.bit.label}: index {_f(min(idx) if idx else None)} to "
                   f"{_f(max(idx) if idx else None)} dB (median "
                   f"{_f(float(np.median(idx)) if idx else None)}), flagged (above "
                   f"{threshold:g} dB and the noise level of its estimate) in "
                   f"{len(flagged)} of {len(r.steps)} steps"
                   + (f" ({'; '.join(flagged)})" if flagged else "") + ".")
        ratios = [s["regenerative"][sig]["peak_frequency_Hz"] / s["regenerative"]["line_Hz"]
                  for s in r.steps if s["regenerative_flagged"] for sig in ("fz", "mz")
                  if s["regenerative"][sig]["peak_frequency_Hz"] is not None
                  and s["regenerative"][sig]["index_dB"] is not None
                  and s["regenerative"][sig]["index_dB"] > threshold]
        if ratios:
            out.append(f"  The flagged peaks sit at {min(ratios):.3f} to {max(ratios):.3f} times "
                       "5 f_rot (peak bin of the Welch spectrum).")
    for key, pts in decay.items():
        vals = [p[1] for p in pts if p[1] is not None]
        label = next(b.label for b in bits if b.key == key)
        if vals:
            out.append(f"- One {settings.decay_s:g} s step at {settings.decay_rpm:g} rpm from "
                       f"rest, {label}: index {vals[0]:.1f} dB in the first "
                       f"{settings.decay_revs_per_window:g} revolutions, {vals[-1]:.1f} dB in "
                       f"the last (windows: {', '.join(f'{v:.1f}' for v in vals)} dB).")
    uniform_stable = charts[bits[0].key][1].stable
    for bit in bits:
        chart = charts[bit.key][1]
        out.append(f"- Model chart, {bit.label}: stable fraction {chart.stable.mean():.4f}, "
                   f"{int(np.sum(chart.stable != uniform_stable))} of {chart.stable.size} "
                   "points differ from the uniform bit.")
    for bit in bits:
        idx = [r["index_dB"] for r in runs[bit.key] if r["index_dB"] is not None]
        off = max(r["off_bottom_fraction"] for r in runs[bit.key])
        out.append(f"- Model time runs (static WOB kept, {settings.model_noise:g} relative "
                   f"noise), {bit.label}: largest 5 f_rot index over the three points "
                   f"{_f(max(idx) if idx else None)} dB; off bottom at most {off:.3f} of the "
                   "time.")
    for bit in bits[1:]:
        shifts = [100 * (r["v"][bit.key] / r["v"][bits[0].key] - 1) for r in limits]
        out.append(f"- Torsional stability limit v_c(omega0), {bit.label} against uniform: "
                   f"{min(shifts):+.3f} % to {max(shifts):+.3f} % over omega0 "
                   f"{LIMIT_OMEGA0[0]:g}..{LIMIT_OMEGA0[-1]:g}.")
    return out + [""]


def conclusions(bits: Sequence[Bit], rig_results: Sequence[BitResult],
                charts: dict[str, tuple[Any, Any]], runs: dict[str, list[dict[str, Any]]],
                limits: list[dict[str, Any]]) -> list[str]:
    """What the measured numbers say, with the numbers; explanations marked as heuristic."""
    uni, others = bits[0], bits[1:]
    flagged = {r.bit.key: sum(1 for s in r.steps if s["regenerative_flagged"])
               for r in rig_results}
    n_steps = len(rig_results[0].steps)
    shift = {b.key: [100 * (r["v"][b.key] / r["v"][uni.key] - 1) for r in limits]
             for b in others}
    strong = others[-1]
    share = [r["share"] for r in limits]
    s_diff = [100 * r["s_diff"][strong.key] for r in limits]
    small_lag = [r for r in limits if r["w_tau"] <= 0.2]
    run_idx = [r["index_dB"] for b in bits for r in runs[b.key] if r["index_dB"] is not None]
    off = max(r["off_bottom_fraction"] for b in bits for r in runs[b.key])
    load = [r["load_ratio"] for b in bits for r in runs[b.key]]
    uniform_stable = charts[uni.key][1].stable
    differ = {b.key: int(np.sum(charts[b.key][1].stable != uniform_stable)) for b in others}
    size = uniform_stable.size
    p3 = {b.key: runs[b.key][2] for b in bits}
    out = [
        "## Conclusions",
        "",
        f"1. **Simulated rig** (its TOB law is an assumption, see Notes): the uniform bit's "
        f"5 f_rot line is flagged in {flagged[uni.key]} of {n_steps} steps, "
        + ", ".join(f"the {b.label} bit's in {flagged[b.key]} of {n_steps}" for b in others)
        + ". On this plant uneven spacing removes the line, as the seed reports for the rig's "
        "bit. Why (heuristic, not derived): see Reading the numbers.",
        f"2. **The model's torsional stability limit does not move with the spacing.** Over "
        f"omega0 {LIMIT_OMEGA0[0]:g}..{LIMIT_OMEGA0[-1]:g} the limit v_c changes by "
        + "; ".join(f"{min(shift[b.key]):+.3f} % to {max(shift[b.key]):+.3f} % for the "
                    f"{b.label} bit" for b in others)
        + ". So in this model uneven spacing does not remove the torsional instability (the "
        "one behind stick-slip) that the seed's Section 4 hopes it would; the strongly uneven "
        "bit's change is of the order of 0.1 %, not below it at every omega0.",
        f"3. **Why the limit barely moves (measured; the explanation is partly heuristic).** "
        f"On the imaginary axis v(w) = B/S + psi B/A and only the blade sum S depends on the "
        f"spacing. At the limit the spacing-independent term psi Re(B/A) carries "
        f"{min(share):.3f} to {max(share):.3f} of v_c, and S of the {strong.label} bit differs "
        f"from the uniform one by {min(s_diff):.2f} % to {max(s_diff):.2f} % (largest at low "
        "omega0), while v_c moves by about 0.1 % throughout. The first-order argument (S = "
        "2 pi l / omega0 + O((l tau)^2), the same for every spacing) accounts for the "
        "high-speed end only, where the longest delay's phase lag w tau_max is small (<= 0.2 "
        f"for omega0 >= "
        f"{min(r['omega0'] for r in small_lag) if small_lag else float('nan'):g}); at low "
        "omega0 the lags are O(1) and S does depend on the spacing, and that the limit still "
        "stays put we attribute (heuristically, from the share above) to the dominance of the "
        "axial-coupling term psi B/A.",
        f"4. **What the spacing does change: the other lobes.** {differ[strong.key]} of {size} "
        f"chart points change stability for the {strong.label} bit ({differ[others[0].key]} for "
        f"the {others[0].label} bit); at ({SEED_POINTS[2][0]:g}, {SEED_POINTS[2][1]:g}) the "
        f"rightmost root (Im {p3[uni.key]['root_im']:.3f}) has real part "
        + ", ".join(f"{p3[b.key]['abscissa']:+.4f} ({b.label})" for b in bits)
        + ": it moves, but stays unstable. In the noise-driven runs there the uniform bit "
        f"sticks {p3[uni.key]['stick_fraction']:.3f} and is off bottom "
        f"{p3[uni.key]['off_bottom_fraction']:.3f} of the time, the {strong.label} bit "
        f"{p3[strong.key]['stick_fraction']:.3f} and {p3[strong.key]['off_bottom_fraction']:.3f}"
        " (one run each, seed 0: not a regime map).",
        f"5. **Noise-driven model runs** (static WOB kept: mean load / w0 "
        f"{min(load):.4f} to {max(load):.4f}, off bottom at most {off:.3f} of the time): the "
        f"5 f_rot index is at most {max(run_idx):.1f} dB for every bit at the three points, "
        "below the 10 dB threshold: random forcing leaves no line in the model for any bit. "
        "The reading that the regenerative term vanishes at k n f_rot (so forcing there is "
        "not amplified) is heuristic for the unstable points, where the runs are nonlinear.",
        "",
    ]
    return out


def write_doc(doc: Path, figures: Path, settings: StudySettings, bits: Sequence[Bit],
              rig_results: Sequence[BitResult],
              decay: dict[str, list[tuple[float, float | None]]],
              charts: dict[str, tuple[Any, Any]],
              runs: dict[str, list[dict[str, Any]]], limits: list[dict[str, Any]],
              threshold: float, wall_s: float) -> None:
    rel = Path("figures")
    lines = [
        "# Regenerative effect: uniform against uneven blade spacing",
        "",
        "Made by `python tools/regenerative_study.py` (this page and the figures under",
        "`docs/figures/regen-*.png` are its output; every number below was measured by that",
        f"run, {wall_s:.0f} s on 2 cores{', QUICK settings: smoke test only' if settings.quick else ''}).",
        "",
        "The seed (Wiercigroch et al. 2017, Section 3.2) argues that a regenerative effect of the",
        "rig's 5-blade bit would show as a strong line at 5 f_rot in the WOB and TOB spectra, that",
        "none is seen, and (Section 4) that the uneven blade spacing of real drag bits is why. Here",
        "the same check is run on the project's simulated rig and on the drill-string model with",
        "three bits:",
        "",
        "| bit | blade spacing (deg) |",
        "|---|---|",
    ]
    for bit in bits:
        lines.append(f"| {bit.label} | {', '.join(f'{a:g}' for a in bit.blades_deg)} |")
    lines += [
        "",
        "**Regenerative index**: `10 log10(peak / floor)` of the PSD at 5 f_rot (peak within",
        "+-4 % of the line, floor the median PSD of 5 f_rot (1 +- 0.5) without the peak), the",
        f"larger of Fz and Mz; a step shows the effect above {threshold:g} dB",
        "(`config/analysis.yaml`, `regenerative`). f_rot is the measured bottom speed / 2 pi.",
        "",
    ]
    lines += findings(settings, bits, rig_results, decay, charts, runs, limits, threshold)
    lines += conclusions(bits, rig_results, charts, runs, limits)
    lines += [
        "## 1. Simulated rig (sim.rig, rigid shaft, as in the TOB experiment)",
        "",
        f"Each bit: stacks {list(settings.stacks)} disks, speeds {list(settings.speeds_rpm)} rpm,",
        f"{settings.settle_s:g} s to settle after each speed change, then a {settings.window_s:g} s",
        "averaging window (the `step_settled`..`step_done` events). The session is recorded to",
        "MCAP and analysed from its raw CAN frames with `rig.analysis` (what `rig analyze` does).",
        "",
        "| WOB (kN) | rpm | " + " | ".join(f"{r.bit.label}: Fz / Mz (dB)" for r in rig_results)
        + " |",
        "|---|---|" + "---|" * len(rig_results),
    ]
    for i, s0 in enumerate(rig_results[0].steps):
        cells = []
        for r in rig_results:
            reg = r.steps[i]["regenerative"]
            mark = " **flagged**" if r.steps[i]["regenerative_flagged"] else ""
            cells.append(f"{_f(reg['fz']['index_dB'])} / {_f(reg['mz']['index_dB'])}{mark}")
        lines.append(f"| {s0['wob_mean_N'] / 1000:.2f} | {s0['bottom_speed_mean_rpm']:.1f} | "
                     + " | ".join(cells) + " |")
    lines += ["", ("| bit | max index (dB) | median index (dB) | steps flagged | TOB mean at "
                   "the fastest step (N m) | TOB std there (N m) |"), "|---|---|---|---|---|---|"]
    for r in rig_results:
        idx = [s["regenerative_index_dB"] for s in r.steps
               if s["regenerative_index_dB"] is not None]
        flagged = sum(1 for s in r.steps if s["regenerative_flagged"])
        last = r.steps[-1]
        lines.append(f"| {r.bit.label} | {_f(max(idx) if idx else None)} | "
                     f"{_f(float(np.median(idx)) if idx else None)} | {flagged} of "
                     f"{len(r.steps)} | {_f(last['tob_mean_Nm'], '.2f')} | "
                     f"{_f(last['tob_std_Nm'], '.3f')} |")
    lines += [
        "",
        f"![sim rig index]({rel / 'regen-simrig-index.png'})",
        "",
        f"![sim rig spectra]({rel / 'regen-simrig-spectra.png'})",
        "",
        "### Does the line decay? One long step from rest",
        "",
        (f"{settings.decay_disks} disks, {settings.decay_rpm:g} rpm commanded from rest, "
         f"{settings.decay_s:g} s recorded; the index"),
        f"in consecutive windows of {settings.decay_revs_per_window:g} revolutions:",
        "",
        "| revolutions (window centre) | " + " | ".join(
            next(b.label for b in bits if b.key == k) for k in decay) + " |",
        "|---|" + "---|" * len(decay),
    ]
    keys = list(decay)
    for i, (rev, _) in enumerate(decay[keys[0]]):
        lines.append(f"| {rev:.1f} | " + " | ".join(
            _f(decay[k][i][1]) if i < len(decay[k]) else "n/a" for k in keys) + " |")
    lines += [
        "",
        f"![decay]({rel / 'regen-simrig-decay.png'})",
        "",
        "## 2. Drill-string model (sim.model, seed Table 1 with 5 blades)",
        "",
        "### Stability charts",
        "",
        f"Spectral abscissa on a {settings.chart_omega0[2]} x {settings.chart_v[2]} grid,",
        (f"omega0 {settings.chart_omega0[0]:g}..{settings.chart_omega0[1]:g}, v "
         f"{settings.chart_v[0]:g}..{settings.chart_v[1]:g} "
         "(`sim.model.stability.stability_chart`,"),
        "drawn by `rig stability chart`'s `plot_chart` with the uniform bit's D-subdivision curves",
        "dashed, as `rig stability chart --blades-deg ... --overlay-uniform` does).",
        "",
        "| bit | stable fraction of the grid | grid points whose stability differs from uniform | "
        + " | ".join(f"abscissa at ({w:g}, {v:g})" for w, v in SEED_POINTS) + " |",
        "|---|---|---|" + "---|" * len(SEED_POINTS),
    ]
    uniform_stable = charts[bits[0].key][1].stable
    for bit in bits:
        chart = charts[bit.key][1]
        differ = int(np.sum(chart.stable != uniform_stable))
        absc = [next(r["abscissa"] for r in runs[bit.key] if (r["omega0"], r["v"]) == p)
                for p in SEED_POINTS]
        lines.append(f"| {bit.label} | {chart.stable.mean():.4f} | {differ} of "
                     f"{chart.stable.size} | " + " | ".join(f"{a:+.4f}" for a in absc) + " |")
    for bit in bits[1:]:
        lines += ["", f"![chart {bit.key}]({rel / f'regen-chart-{bit.key}.png'})"]
    lines += [
        "",
        "### Time simulations with a random hook load",
        "",
        ("`sim.model.forcing.noise_driven_run` at the seed's three chart points: the static "
         "WOB w0 of steady"),
        (f"drilling kept, a hook load {settings.model_noise:g} w0 N(0,1) redrawn every "
         f"{settings.model_sample_dt:g} (dimensionless time), so the load on the bit is"),
        (f"w0 (1 + {settings.model_noise:g} N); {settings.model_duration:g} long, the first "
         f"{settings.model_discard:g} dropped. Index of the 5 f_rot line in the depth of cut"),
        "(cutting WOB and TOB are proportional to it) and in the bit speed phi'; the mean load",
        "and depth of cut relative to the static w0 and the steady 2 pi v.",
        "",
        "| point (omega0, v) | bit | abscissa | index depth / speed (dB) | stick | off bottom "
        "| mean load / w0 | mean depth / 2 pi v |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, (w, v) in enumerate(SEED_POINTS):
        for b in bits:
            r = runs[b.key][i]
            lines.append(f"| ({w:g}, {v:g}) | {b.label} | {r['abscissa']:+.4f} | "
                         f"{_f(r['index_depth_dB'])} / {_f(r['index_speed_dB'])} | "
                         f"{r['stick_fraction']:.3f} | {r['off_bottom_fraction']:.3f} | "
                         f"{r['load_ratio']:.4f} | {r['depth_ratio']:.3f} |")
    lines += [
        "",
        "### The torsional stability limit against blade spacing",
        "",
        "v_c(omega0): the smallest v at which the torsional mode (crossing frequency w near 1)",
        "becomes unstable, from the D-subdivision (`sim.model.dsub.torsional_limit`, Im v(w) = 0",
        "by bisection; checked against the collocation roots in `tests/test_model_stability.py`).",
        "v(w) = B/S + psi B/A on the imaginary axis: only the blade sum S depends on the spacing.",
        "Columns: the uniform bit's w and v_c, the other bits' v_c change, the share of v_c",
        "carried by the spacing-independent term psi Re(B/A), |S / S_uniform - 1| at the uniform",
        "crossing, and w tau_max (the phase lag of the longest blade delay).",
        "",
        "| omega0 | w | v_c uniform | " + " | ".join(f"{b.label}: v_c change" for b in bits[1:])
        + " | psi Re(B/A) / v_c | " + " | ".join(f"{b.label}: S change" for b in bits[1:])
        + " | w tau_max |",
        "|---|---|---|" + "---|" * (2 * (len(bits) - 1)) + "---|---|",
    ]
    for r in limits:
        vu = r["v"][bits[0].key]
        lines.append(f"| {r['omega0']:g} | {r['omega']:.4f} | {vu:.5f} | " + " | ".join(
            f"{100 * (r['v'][b.key] / vu - 1):+.4f} %" for b in bits[1:])
            + f" | {r['share']:.3f} | " + " | ".join(
            f"{100 * r['s_diff'][b.key]:.2f} %" for b in bits[1:]) + f" | {r['w_tau']:.3f} |")
    lines += ["", f"![model spectra]({rel / 'regen-model-spectra.png'})", ""]
    lines += [
        "## Reproduce",
        "",
        "```",
        ".venv/bin/python tools/regenerative_study.py          # this page and its figures",
        "rig stability chart --blades-deg 66,78,70,74,72 --overlay-uniform --out chart.png",
        "rig analyze RECORDING.mcap --out DIR                  # the index on any recording",
        "```",
        "",
    ]
    doc.write_text("\n".join(lines) + NOTES, encoding="utf-8")


NOTES = """
## Reading the numbers

- Why a uniform bit keeps its line in the simulated rig (a heuristic reading, not derived
  from the nonlinear plant): with equal spacing every blade cuts,
  one pitch later, exactly the surface its predecessor left, so a 5-fold waviness of the
  bottom hole maps onto itself and is renewed at every blade passage (the delay term
  1 - exp(-2 pi l / (n omega0)) of MODEL.md vanishes at l = i k n omega0). Any excitation
  (rock heterogeneity, start-up transient) that leaves such a pattern keeps feeding the
  5 f_rot line. With uneven spacing the pattern does not map onto itself: the line stays at
  the floor, as the seed reports for the rig's bit.
- Where the flagged peaks sit (findings) is the peak bin of a spectrum whose resolution is
  f_rot / 4, so it locates the line only to within that bin width.
- Stability charts: the grid-point counts above say how much of the chart changes sign
  between the bits; the abscissa table shows how far the seed's three points move. The
  noise-driven model runs keep the static WOB (the hook load is noise around its static value
  0; an earlier version passed w0 (1 + noise) as the hook load, which took the whole WOB off
  the bit and lifted it off at the start). At the stable point they measure the line in the
  linear regime, where the regenerative term is zero at exactly k n f_rot (heuristic: random
  forcing is then not amplified there); at the unstable points the runs are nonlinear.

## Notes and limits

- The simulated rig is the project's own plant (`config/sim.yaml`): bit-rock law of the
  seed's Eqs 1-3 with a bottom-hole profile per blade, rigid shaft, a speed-controlled motor
  and sensor models. Its TOB characteristic is an assumption (see `config/sim.yaml`), so the
  numbers show what the analysis measures on that plant, not what the real rig does.
- The model part uses the seed's field-scale Table 1 (not the lab rig's parameters) with its
  4 blades replaced by the three 5-blade bits; the seed's chart points are for its 4-blade
  case and serve here only as fixed reference points.
- The index of a step is a ratio of one PSD value to a median: with K Welch segments its
  scatter is about 4.3/sqrt(K) dB (`index_sd_dB` in `rig analyze --json`), so short windows
  at low speed give rough values; steps whose spectrum cannot resolve 5 f_rot give n/a.
"""


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--doc", default=str(ROOT / "docs" / "regenerative-study.md"))
    parser.add_argument("--figures", default=str(ROOT / "docs" / "figures"))
    parser.add_argument("--work", default=None, help="folder for the recordings")
    parser.add_argument("--quick", action="store_true", help="short smoke-test settings")
    args = parser.parse_args(argv)

    from rig.commands.stability import plot_chart
    from rig.config.analysis import load_analysis_config
    from rig.config.sim import load_plant_config

    start = time.perf_counter()
    settings = StudySettings()
    if args.quick:
        settings = StudySettings(stacks=(4,), speeds_rpm=(54.0,), settle_s=5.0, window_s=10.0,
                                 chart_omega0=(0.5, 12.0, 24), chart_v=(0.0, 2.0, 21),
                                 model_duration=150.0, model_discard=50.0, decay_s=60.0,
                                 decay_revs_per_window=4.0, quick=True)
    rig_deg = [float(a) for a in load_plant_config()["bit"]["blade_spacing_deg"]]
    bits = [Bit("uniform", "uniform 5 x 72", UNIFORM_DEG),
            Bit("rig", "rig (uneven)", rig_deg),
            Bit("strong", "strongly uneven", STRONG_DEG)]
    figures = Path(args.figures)
    figures.mkdir(parents=True, exist_ok=True)
    threshold = load_analysis_config().regenerative.threshold_dB

    with tempfile.TemporaryDirectory(prefix="regen-study-") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        rig_results = sim_rig_part(bits, settings, work)
        decay = decay_part(bits[:2], work, settings.decay_rpm, settings.decay_disks,
                           settings.decay_s, settings.decay_revs_per_window)
    fastest = max(range(len(rig_results[0].steps)),
                  key=lambda i: (rig_results[0].steps[i]["stack_index"] or 0,
                                 rig_results[0].steps[i]["speed_cmd_rpm"] or 0))
    figure_sim_rig_spectra(rig_results, fastest, figures / "regen-simrig-spectra.png")
    figure_sim_rig_index(rig_results, threshold, figures / "regen-simrig-index.png")
    figure_decay(decay, bits[:2], threshold, figures / "regen-simrig-decay.png")

    charts = {}
    runs = {}
    for bit in bits:
        charts[bit.key] = model_chart(bit, settings)
        runs[bit.key] = model_time_runs(bit, settings)
        print(f"model, {bit.label}: stable fraction {charts[bit.key][1].stable.mean():.4f}",
              file=sys.stderr)
    uniform_model = charts["uniform"][0].dimensionless()
    for bit in bits[1:]:
        physical, chart = charts[bit.key]
        plot_chart(chart, physical.dimensionless(), str(figures / f"regen-chart-{bit.key}.png"),
                   physical=physical, uniform_model=uniform_model)
    figure_model_spectra(runs, bits, 0, figures / "regen-model-spectra.png")
    limits = torsional_limits(bits)
    write_doc(Path(args.doc), figures, settings, bits, rig_results, decay, charts, runs, limits,
              threshold, time.perf_counter() - start)
    print(f"wrote {args.doc} and figures in {figures} "
          f"({time.perf_counter() - start:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
