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
    """Noise-driven simulations at the seed's points: index of the 5 f_rot line in the depth
    of cut (the cutting WOB and TOB are proportional to it) and in the bit speed."""
    from rig.analysis.spectra import regenerative_check, welch_spectrum
    from rig.config.analysis import RegenerativeSettings, SpectralSettings
    from rig.config.model import load_model
    from sim.model.simulate import DrillStringSimulator
    from sim.model.stability import rightmost_roots

    model = load_model().with_blades(bit.blades_deg).dimensionless()
    spectral = SpectralSettings(segment_revolutions=16, overlap=0.5, min_segment_s=20.0,
                                max_frequency_Hz=1e9)
    regen = RegenerativeSettings()
    out = []
    for omega0, v in SEED_POINTS:
        rng = np.random.default_rng(seed)
        sim = DrillStringSimulator(model, omega0, v, perturb=0.01)
        load = model.steady_load(v)
        dt = settings.model_sample_dt
        n = round(settings.model_duration / dt)
        depth = np.empty(n)
        speed = np.empty(n)
        stuck = 0
        for k in range(n):
            state = sim.advance(dt, hook_load=load * (1.0 + settings.model_noise
                                                      * rng.standard_normal()))
            speed[k] = state[3]
            depth[k] = sim.depth_of_cut
            stuck += state[3] == 0.0
        keep = round(settings.model_discard / dt)
        f_rot = omega0 / (2 * math.pi)
        d_spec = welch_spectrum(depth[keep:], 1 / dt, f_rot, spectral)
        w_spec = welch_spectrum(speed[keep:], 1 / dt, f_rot, spectral)
        check = regenerative_check(d_spec, w_spec, f_rot, 5, regen)
        root = rightmost_roots(model, omega0, v, n_roots=2)[0]
        out.append({"omega0": omega0, "v": v, "abscissa": root.re, "root_im": root.im,
                    "index_depth_dB": check.fz.index_dB, "index_speed_dB": check.mz.index_dB,
                    "index_dB": check.index_dB, "stick_fraction": stuck / n,
                    "depth_std": float(np.std(depth[keep:])),
                    "spectrum": d_spec, "f_rot": f_rot})
    return out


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
             threshold: float) -> list[str]:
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
        out.append(f"- Model time runs, {bit.label}: largest 5 f_rot index over the three "
                   f"points {_f(max(idx) if idx else None)} dB.")
    return out + [""]


def write_doc(doc: Path, figures: Path, settings: StudySettings, bits: Sequence[Bit],
              rig_results: Sequence[BitResult],
              decay: dict[str, list[tuple[float, float | None]]],
              charts: dict[str, tuple[Any, Any]],
              runs: dict[str, list[dict[str, Any]]], threshold: float, wall_s: float) -> None:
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
    lines += findings(settings, bits, rig_results, decay, charts, runs, threshold)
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
        ("`DrillStringSimulator` at the seed's three chart points, hook load w0 (1 + "
         f"{settings.model_noise:g} N(0,1))"),
        (f"redrawn every {settings.model_sample_dt:g} (dimensionless time), "
         f"{settings.model_duration:g} long, the first {settings.model_discard:g} dropped;"),
        "index of the 5 f_rot line in the depth of cut (cutting WOB and TOB are proportional to",
        "it) and in the bit speed phi'.",
        "",
        "| point (omega0, v) | " + " | ".join(f"{b.label}: depth / speed (dB)" for b in bits)
        + " | stick fraction (" + ", ".join(b.key for b in bits) + ") |",
        "|---|" + "---|" * len(bits) + "---|",
    ]
    for i, (w, v) in enumerate(SEED_POINTS):
        cells = [f"{_f(runs[b.key][i]['index_depth_dB'])} / {_f(runs[b.key][i]['index_speed_dB'])}"
                 for b in bits]
        sticks = ", ".join(f"{runs[b.key][i]['stick_fraction']:.3f}" for b in bits)
        lines.append(f"| ({w:g}, {v:g}) | " + " | ".join(cells) + f" | {sticks} |")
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

- Why a uniform bit keeps its line in the simulated rig: with equal spacing every blade cuts,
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
  noise-driven model runs measure the line in the linear regime, where the regenerative term
  is zero at exactly k n f_rot: random forcing then leaves no peak there for any bit.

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
    write_doc(Path(args.doc), figures, settings, bits, rig_results, decay, charts, runs,
              threshold, time.perf_counter() - start)
    print(f"wrote {args.doc} and figures in {figures} "
          f"({time.perf_counter() - start:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
