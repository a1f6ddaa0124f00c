"""``rig stability roots|chart``: linear stability of steady drilling (the model of the seed).

    rig stability roots --omega0 W --v V [--model PATH] [--blades-deg A,B,...] [--nodes N] [--json]
    rig stability chart [--omega0 LO:HI:N] [--v LO:HI:N] [--model PATH] [--blades-deg ...]
                        [--overlay-uniform] [--workers K] [--out chart.png] [--csv chart.csv] [--json]

(omega0, v) is the dimensionless operating point of ``sim.model.params``; the roots are the
rightmost characteristic roots (``sim.model.stability``), the chart is the spectral abscissa
over a grid with the D-subdivision curves (``sim.model.dsub``) on top.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

# The three labelled points of the seed's Fig. 3: (omega0, v).
from sim.model.dsub import SEED_POINTS

DEFAULT_OMEGA0_RANGE = "0.5:12:200"
DEFAULT_V_RANGE = "0:2:200"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="stability_command", metavar="{roots,chart}")
    roots = sub.add_parser("roots", help="rightmost characteristic roots at one operating point",
                           description="Rightmost characteristic roots at (omega0, v): "
                           "Chebyshev collocation of the generator, Newton polish.")
    roots.add_argument("--omega0", type=float, required=True, help="dimensionless rotary speed")
    roots.add_argument("--v", type=float, required=True,
                       help="dimensionless feed per radian v = v0 / omega0")
    _common(roots)
    roots.add_argument("--nodes", type=int, default=None,
                       help="Chebyshev nodes (default: enough for converged rightmost roots)")
    roots.add_argument("--n-roots", type=int, default=6, help="how many roots, at least 6 (default 6)")

    chart = sub.add_parser("chart", help="stability chart over an (omega0, v) grid",
                           description="Spectral abscissa over an (omega0, v) grid with the "
                           "D-subdivision curves, like the seed's Fig. 3.")
    chart.add_argument("--omega0", default=DEFAULT_OMEGA0_RANGE, metavar="LO:HI:N",
                       help=f"omega0 grid (default {DEFAULT_OMEGA0_RANGE})")
    chart.add_argument("--v", default=DEFAULT_V_RANGE, metavar="LO:HI:N",
                       help=f"v grid (default {DEFAULT_V_RANGE})")
    _common(chart)
    chart.add_argument("--overlay-uniform", action="store_true",
                       help="with --blades-deg: also draw the uniform blades' boundaries")
    chart.add_argument("--workers", type=int, default=None,
                       help="processes (default: one per core; 1: in this process)")
    chart.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="tcp://HOST:PORT: a Dask scheduler's workers; local:N: a Dask "
                       "LocalCluster of N workers (instead of --workers; as rig sweep)")
    chart.add_argument("--out", metavar="PNG", default=None, help="write the chart figure")
    chart.add_argument("--csv", metavar="CSV", default=None,
                       help="write omega0,v,abscissa,stable per grid point")
    chart.add_argument("--force", action="store_true",
                       help="replace an existing --out or --csv file")


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", metavar="PATH", default=None,
                        help="model parameter file (default config/models/nandakumar2013.yaml)")
    parser.add_argument("--blades-deg", metavar="A,B,...", default=None,
                        help="blade angles in degrees (each > 0, sum 360); default: the model's")
    parser.add_argument("--json", action="store_true", help="print JSON on stdout")


def run(args: argparse.Namespace) -> int:
    command = getattr(args, "stability_command", None)
    if command == "roots":
        return _run_roots(args)
    if command == "chart":
        return _run_chart(args)
    print("rig stability: choose a subcommand: roots or chart (see rig stability --help)",
          file=sys.stderr)
    return 2


# ------------------------------------------------------------------------------------ helpers
def parse_range(text: str, option: str, positive: bool = False) -> Any:
    """``LO:HI:N`` -> numpy grid of N points from LO to HI; ``ConfigError`` otherwise."""
    import numpy as np

    from rig.errors import ConfigError

    expected = "LO:HI:N with finite LO < HI and an integer N >= 2" + (
        ", LO > 0" if positive else "")
    parts = text.split(":")
    if len(parts) != 3:
        raise ConfigError(option, "range", expected, text)
    try:
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError as err:
        raise ConfigError(option, "range", expected, text) from err
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi and n >= 2):
        raise ConfigError(option, "range", expected, text)
    if positive and lo <= 0:
        raise ConfigError(option, "range", expected, text)
    if n > 4000:
        raise ConfigError(option, "range", "at most 4000 points per axis", text)
    return np.linspace(lo, hi, n)


def _load(args: argparse.Namespace) -> tuple[Any, Any]:
    """(PhysicalParams, ModelParams) from --model and --blades-deg."""
    from rig.config.model import load_model
    from sim.model.params import parse_blade_angles_deg

    physical = load_model(args.model)
    if args.blades_deg is not None:
        parse_blade_angles_deg(args.blades_deg)  # validates: ConfigError naming the option
        physical = physical.with_blades(
            [float(part) for part in args.blades_deg.split(",") if part.strip()])
    return physical, physical.dimensionless()


def _blades_text(model: Any) -> str:
    degrees = [math.degrees(a) for a in model.blade_angles_rad]
    if len(set(model.blade_angles_rad)) == 1:
        return f"{len(degrees)} uniform blades"
    return "blades " + ",".join(f"{d:g}" for d in degrees) + " deg"


# -------------------------------------------------------------------------------------- roots
def _run_roots(args: argparse.Namespace) -> int:
    from rig.errors import ConfigError
    from sim.model.params import to_physical
    from sim.model.stability import rightmost_roots

    if not (math.isfinite(args.omega0) and args.omega0 > 0):
        raise ConfigError("--omega0", "omega0", "a finite number > 0", args.omega0)
    if not math.isfinite(args.v):
        raise ConfigError("--v", "v", "a finite number", args.v)
    if args.nodes is not None and not 2 <= args.nodes <= 640:
        raise ConfigError("--nodes", "nodes", "an integer in [2, 640]", args.nodes)
    if args.n_roots < 1:
        raise ConfigError("--n-roots", "n_roots", "an integer >= 1", args.n_roots)
    physical, model = _load(args)
    roots = rightmost_roots(model, args.omega0, args.v, n_roots=max(6, args.n_roots),
                            nodes=args.nodes)
    point = to_physical(physical, args.omega0, args.v).as_dict()
    report = {
        "omega0": args.omega0,
        "v": args.v,
        "stable": bool(roots[0].re < 0.0),
        "abscissa": roots[0].re,
        "blade_angles_deg": [math.degrees(a) for a in model.blade_angles_rad],
        "roots": [r.as_dict() for r in roots],
        "operating_point": point,
    }
    if args.json:
        json.dump(report, sys.stdout, indent=1, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    verdict = "STABLE" if report["stable"] else "UNSTABLE"
    print(f"omega0 = {args.omega0:g}, v = {args.v:g} ({_blades_text(model)}): {verdict}, "
          f"spectral abscissa {roots[0].re:+.6g}")
    print(f"operating point: {point['rpm']:.4g} rpm, WOB {point['wob_kN']:.4g} kN, "
          f"ROP {point['rop_m_per_h']:.4g} m/h, depth of cut "
          f"{point['depth_of_cut_mm_per_rev']:.4g} mm/rev")
    print(f"{'#':>3} {'Re':>14} {'Im':>14} {'residual':>10}")
    for i, r in enumerate(roots, 1):
        print(f"{i:>3} {r.re:>+14.8f} {r.im:>+14.8f} {r.residual:>10.1e}")
    return 0


# -------------------------------------------------------------------------------------- chart
def _run_chart(args: argparse.Namespace) -> int:
    from rig.errors import ConfigError
    from sim.model.stability import stability_chart

    omega0 = parse_range(args.omega0, "--omega0", positive=True)
    v = parse_range(args.v, "--v")
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", "workers", "an integer >= 1", args.workers)
    if args.overlay_uniform and args.blades_deg is None:
        raise ConfigError("--overlay-uniform", "blades", "--blades-deg as well", "no --blades-deg")
    _check_chart_outputs(args)
    physical, model = _load(args)
    if args.scheduler is not None:
        chart = _chart_on_scheduler(args, model, omega0, v)
    elif args.json:
        chart = stability_chart(model, omega0, v, workers=args.workers)
    else:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        # auto_refresh off: no refresh thread while the process pool forks its workers.
        with Progress(TextColumn("stability chart"), BarColumn(),
                      TextColumn("{task.completed}/{task.total} rows"), TimeElapsedColumn(),
                      console=Console(stderr=True), transient=True,
                      auto_refresh=False) as bar:
            task = bar.add_task("chart", total=v.size)

            def progress(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)
                bar.refresh()

            chart = stability_chart(model, omega0, v, workers=args.workers, progress=progress)
    from rig.output import atomic_output

    inputs = [p for p in (args.model,) if p]
    if args.csv:
        with atomic_output(args.csv, force=args.force, inputs=inputs) as tmp:
            _write_csv(str(tmp), chart)
    if args.out:
        uniform = physical.with_blades(len(model.blade_angles_rad)).dimensionless() \
            if args.overlay_uniform else None
        with atomic_output(args.out, force=args.force, inputs=inputs) as tmp:
            plot_chart(chart, model, str(tmp), physical=physical, uniform_model=uniform)
    if args.json:
        report = chart.as_dict()
        report["blade_angles_deg"] = [math.degrees(a) for a in model.blade_angles_rad]
        json.dump(report, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    stable = chart.stable
    print(f"stability chart ({_blades_text(model)}): {v.size} x {omega0.size} points, "
          f"{100.0 * stable.mean():.1f} % stable, omega0 {omega0[0]:g}..{omega0[-1]:g}, "
          f"v {v[0]:g}..{v[-1]:g}")
    for path in (args.out, args.csv):
        if path:
            print(f"wrote {path}")
    return 0


#: figure formats of --out (matplotlib picks the format from the suffix)
FIGURE_SUFFIXES = (".png", ".pdf", ".svg")


def _check_chart_outputs(args: argparse.Namespace) -> None:
    """--out and --csv: right suffix, distinct, not an input, no clobber: before any work."""
    from rig.commands.flags import FlagError, suffix
    from rig.output import check_output

    inputs = [p for p in (args.model,) if p]
    if args.out:
        suffix("--out", args.out, FIGURE_SUFFIXES, "a figure file name")
        check_output(args.out, force=args.force, inputs=inputs)
    if args.csv:
        suffix("--csv", args.csv, (".csv",), "a CSV file name")
        check_output(args.csv, force=args.force, inputs=inputs)
    if args.out and args.csv and Path(args.out).resolve() == Path(args.csv).resolve():
        raise FlagError("--csv", "a file other than --out", args.csv)


def _write_csv(path: str, chart: Any) -> None:
    import csv

    from rig.errors import ConfigError

    try:
        with open(path, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(["omega0", "v", "abscissa", "stable"])
            for i, v in enumerate(chart.v):
                for j, w in enumerate(chart.omega0):
                    a = float(chart.abscissa[i, j])
                    writer.writerow([f"{w:.10g}", f"{v:.10g}", f"{a:.10g}", int(a < 0.0)])
    except OSError as err:
        raise ConfigError(path, "--csv", "a writable file", err.strerror or str(err)) from err


def plot_chart(
    chart: Any,
    model: Any,
    path: str,
    physical: Any | None = None,
    uniform_model: Any | None = None,
    seed_points: tuple[tuple[float, float], ...] = SEED_POINTS,
) -> None:
    """The chart figure: unstable region shaded, D-subdivision curves, the seed's points.

    With ``uniform_model`` its boundaries are drawn too (dashed), for a non-uniform ``model``.
    With ``physical`` the top and right axes show rpm and WOB (kN).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from rig.errors import ConfigError
    from sim.model.dsub import boundary_curves

    w, v, a = chart.omega0, chart.v, chart.abscissa
    window = ((float(w[0]), float(w[-1])), (float(v[0]), float(v[-1])))
    fig, ax = plt.subplots(figsize=(8.0, 5.6), dpi=130)
    ax.contourf(w, v, a, levels=[-np.inf, 0.0, np.inf], colors=["#eef4fb", "#f5c6bf"])
    handles: list[Any] = [Patch(facecolor="#f5c6bf", label="unstable (abscissa > 0)"),
                          Patch(facecolor="#eef4fb", edgecolor="0.8",
                                label="stable (abscissa < 0)")]
    if uniform_model is not None:
        for curve in boundary_curves(uniform_model, *window):
            ax.plot(curve.omega0, curve.v, color="0.45", lw=1.0, ls="--")
        handles.append(Line2D([], [], color="0.45", lw=1.0, ls="--",
                              label="D-subdivision, " + _blades_text(uniform_model)))
    for curve in boundary_curves(model, *window):
        ax.plot(curve.omega0, curve.v, color="#1f3b73", lw=1.1)
    label = "D-subdivision (root on the imaginary axis)"
    if uniform_model is not None:
        label = "D-subdivision, " + _blades_text(model)
    handles.append(Line2D([], [], color="#1f3b73", lw=1.1, label=label))
    from rig.sweep.plot import overlay_seed_points

    overlay_seed_points(ax, window, handles, seed_points, ms=6.0)
    ax.set_xlim(*window[0])
    ax.set_ylim(*window[1])
    ax.set_xlabel(r"$\omega_0$  (dimensionless rotary speed)")
    ax.set_ylabel(r"$v = v_0/\omega_0$  (dimensionless feed)")
    p = model
    ax.set_title(f"Linear stability of steady drilling: {_blades_text(model)}\n"
                 rf"$\beta$={p.beta:.3g}, $\psi$={p.psi:.4g}, $\zeta$={p.zeta:g}, "
                 rf"$\kappa$={p.kappa:g}", fontsize=10)
    if physical is not None:
        rpm_per_unit = physical.omega_t * 60.0 / (2.0 * math.pi)
        top = ax.secondary_xaxis("top", functions=(lambda x: x * rpm_per_unit,
                                                   lambda r: r / rpm_per_unit))
        top.set_xlabel("rotary speed (rpm)")
        kn_per_v = physical.xi * physical.a * physical.eps * 2.0 * math.pi * physical.L / 1e3
        kn0 = physical.wear_flat_force_N / 1e3
        right = ax.secondary_yaxis("right", functions=(lambda y: kn0 + kn_per_v * y,
                                                       lambda k: (k - kn0) / kn_per_v))
        right.set_ylabel("weight on bit (kN)")
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.92)
    fig.tight_layout()
    try:
        fig.savefig(path)
    except OSError as err:
        raise ConfigError(path, "--out", "a writable PNG path", err.strerror or str(err)) from err
    finally:
        plt.close(fig)


def _chart_on_scheduler(args: argparse.Namespace, model: Any, omega0: Any, v: Any) -> Any:
    """``--scheduler``: the chart's blocks of rows on the executor of ``rig sweep``."""
    from rig.sweep.execute import open_pool
    from sim.model.stability import stability_chart

    with open_pool(args.workers, args.scheduler) as pool:
        return stability_chart(model, omega0, v, executor=pool.executor, workers=pool.workers)
