"""``rig sweep``: nonlinear regime maps of the drill-string model over an (omega0, v) grid.

    rig sweep --omega0 LO:HI:N --v LO:HI:N [--model PATH] [--blades-deg A,B,...]
              [--duration T] [--dt H] [--perturb P] [--second-perturb P2] [--transient F]
              [--workers K | --scheduler tcp://HOST:PORT | --scheduler local:N]
              [--block-points B] --out STORE [--resume] [--force] [--json]
    rig sweep plot STORE --out map.png

Every point is simulated from steady drilling plus a kick phi'(0) = omega0 (1 + P), the first
fraction F of the run is discarded, and the rest classified (``rig.sweep.classify``): decays,
torsional limit cycle, stick-slip, bit-bounce, stick-slip with bit-bounce, with the stick and
bounce fractions, max bit speed / omega0, amplitude and growth rate; the linear spectral
abscissa is stored beside them. Each finished block of points is one Parquet part of STORE,
so a killed sweep goes on with ``--resume`` (same flags) and computes only what is missing.
``--json`` prints the summary (points computed and skipped, wall time, points/s, regimes).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from rig.sweep.errors import SweepUsageError

DEFAULT_DURATION = 2000.0
# Steps well beyond what resolves a blade passage (~0.2 at the seed's points) give nonsense,
# and from dt ~ 1 on the kernel does not return: the sweep refuses them.
MAX_DT = 0.05


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="sweep_command", metavar="{plot}")
    plot = sub.add_parser("plot", help="the regime map and severity maps of a store",
                          description="Regime map with the linear D-subdivision curves and the "
                          "seed's three points, and maps of the severity measures.")
    plot.add_argument("plot_store", metavar="STORE", help="a store written by rig sweep")
    plot.add_argument("--out", dest="plot_out", metavar="PNG", default=None,
                      help="the figure to write (required)")
    plot.add_argument("--force", dest="plot_force", action="store_true",
                      help="replace the figure if it exists")

    parser.add_argument("--omega0", metavar="LO:HI:N", help="omega0 grid (required)")
    parser.add_argument("--v", metavar="LO:HI:N", help="v = v0/omega0 grid (required)")
    parser.add_argument("--model", metavar="PATH", default=None,
                        help="model parameter file (default config/models/nandakumar2013.yaml)")
    parser.add_argument("--blades-deg", metavar="A,B,...", default=None,
                        help="blade angles in degrees, summing to 360 (default: the model's)")
    parser.add_argument("--duration", metavar="T", default=None,
                        help=f"dimensionless duration per point (default {DEFAULT_DURATION:g})")
    parser.add_argument("--dt", metavar="H", default=None, help="time step (default 0.005)")
    parser.add_argument("--perturb", metavar="P", default=None,
                        help="initial bit-speed kick phi'(0) = omega0 (1 + P) (default 0.01)")
    parser.add_argument("--second-perturb", metavar="P2", default=None,
                        help="simulate every point a second time, from phi'(0) = omega0 (1 + "
                        "P2) (e.g. -0.9: the bit nearly at rest), and mark where the two "
                        "settled runs end in different regimes (coexisting attractors; "
                        "doubles the cost)")
    parser.add_argument("--transient", metavar="F", default=None,
                        help="fraction of each run discarded as transient (default 0.5)")
    parser.add_argument("--workers", metavar="K", default=None,
                        help="local worker processes (default: one per core)")
    parser.add_argument("--scheduler", metavar="ADDRESS", default=None,
                        help="tcp://HOST:PORT: a Dask scheduler's workers; local:N: a Dask "
                        "LocalCluster of N workers (instead of --workers)")
    parser.add_argument("--block-points", metavar="B", default=None,
                        help="points per task (default: about 4 tasks per worker, at most "
                        "a minute each)")
    parser.add_argument("--out", metavar="STORE", default=None,
                        help="the store folder to write (required)")
    parser.add_argument("--resume", action="store_true",
                        help="go on with an existing store of the same settings")
    parser.add_argument("--force", action="store_true", help="replace an existing store")
    parser.add_argument("--json", action="store_true", help="print the JSON summary only")


def load_physical(path: str | None) -> Any:
    """The model parameter file (the one place the sweep loads configuration)."""
    from rig.config.model import load_model

    return load_model(path)


def _number(flag: str, text: str | None, default: float, expected: str,
            ok: Any = lambda x: True) -> float:
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        raise SweepUsageError(flag, expected, text) from None
    if not math.isfinite(value) or not ok(value):
        raise SweepUsageError(flag, expected, text)
    return value


def _settings(args: argparse.Namespace) -> Any:
    from rig.sweep.grid import Grid, parse_axis
    from rig.sweep.task import SweepSettings
    from sim.model.params import parse_blade_angles_deg
    from sim.model.simulate import DEFAULT_DT

    grid = Grid(parse_axis(args.omega0, "--omega0", minimum=0.0, strict_minimum=True),
                parse_axis(args.v, "--v", minimum=0.0))
    duration = _number("--duration", args.duration, DEFAULT_DURATION, "a time > 0",
                       lambda x: x > 0)
    dt = _number("--dt", args.dt, DEFAULT_DT,
                 f"a step in (0, {MAX_DT:g}], at most duration / 100",
                 lambda x: 0 < x <= min(MAX_DT, duration / 100))
    if duration / dt > 5e9:
        raise SweepUsageError("--dt", f"a step giving at most 5e9 steps over {duration:g}",
                              args.dt)
    perturb = _number("--perturb", args.perturb, 0.01, "a number > -1", lambda x: x > -1)
    second = (None if args.second_perturb is None else
              _number("--second-perturb", args.second_perturb, 0.0,
                      "a number > -1, other than --perturb",
                      lambda x: x > -1 and x != perturb))
    transient = _number("--transient", args.transient, 0.5, "a fraction in [0, 0.9]",
                        lambda x: 0 <= x <= 0.9)
    physical = load_physical(args.model)
    if args.blades_deg is not None:
        physical = physical.with_blades(
            [math.degrees(a) for a in parse_blade_angles_deg(args.blades_deg)])
    return SweepSettings(grid=grid, model=physical.dimensionless(), duration=duration, dt=dt,
                         perturb=perturb, transient=transient, second_perturb=second), physical


def run(args: argparse.Namespace) -> int:
    if getattr(args, "sweep_command", None) == "plot":
        return _run_plot(args)
    return _run_sweep(args)


def _run_sweep(args: argparse.Namespace) -> int:
    from rig import __version__
    from rig.sweep.execute import open_pool, parse_scheduler, parse_workers, run_sweep
    from rig.sweep.store import SweepStore

    settings, physical = _settings(args)
    workers = parse_workers(args.workers)
    if args.scheduler is not None:
        parse_scheduler(args.scheduler)
        if workers is not None:
            raise SweepUsageError("--workers", "either --workers or --scheduler, not both",
                                  args.workers)
    block_points = None
    if args.block_points is not None:
        block_points = int(_number("--block-points", args.block_points, 0,
                                   "an integer >= 1", lambda x: x >= 1 and x == int(x)))
    if args.out is None:
        raise SweepUsageError("--out", "a store folder", "nothing (the flag is required)")
    SweepStore.check(args.out, settings.as_dict(), resume=args.resume, force=args.force)
    _warm_kernel(settings, quiet=args.json)
    with open_pool(workers, args.scheduler) as pool:
        store = SweepStore.create(args.out, settings.as_dict(), resume=args.resume,
                                  force=args.force,
                                  extra={"rig_version": __version__,
                                         "model_file": str(physical.source_file)})
        summary = _with_progress(lambda progress: run_sweep(
            settings, store, pool, block_points=block_points, progress=progress))
    report = summary.as_dict()
    report["store"] = str(store.path)
    if args.json:
        json.dump(report, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    g = settings.grid
    print(f"sweep {g.v.n} x {g.omega0.n} points (omega0 {g.omega0.text}, v {g.v.text}), "
          f"T = {settings.duration:g}, dt = {settings.dt:g}: {summary.computed} computed, "
          f"{summary.skipped} already stored, in {summary.wall_s:.1f} s on {summary.executor} "
          f"({summary.workers} workers, {summary.points_per_s:.2f} points/s)")
    for name, count in sorted(summary.regimes.items(), key=lambda kv: -kv[1]):
        print(f"  {name:<28} {count}")
    if summary.coexisting is not None:
        print(f"  second start (perturb {settings.second_perturb:g}): {summary.coexisting} "
              f"points with coexisting attractors; {summary.unsettled} points still growing "
              "at the end of the first run (run longer to judge them)")
    print(f"wrote {store.path}")
    return 0


def _warm_kernel(settings: Any, quiet: bool) -> None:
    """Build the compiled kernel once here, not in every local worker at the same time."""
    from sim.model.simulate import kernel_ready, simulate

    if kernel_ready():
        return
    if not quiet:
        print("rig sweep: compiling the simulation kernel (first run only, about 30 s)",
              file=sys.stderr)
    simulate(settings.model, 1.0, 0.1, 100 * settings.dt, dt=settings.dt)


def _with_progress(work: Any) -> Any:
    """Run ``work(progress)`` with a progress bar (points, ETA) when stderr is a terminal."""
    from rich.console import Console

    console = Console(stderr=True)
    if not console.is_terminal:
        return work(None)
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(TextColumn("sweep"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("points"), TimeElapsedColumn(), TextColumn("ETA"),
                  TimeRemainingColumn(), console=console, transient=True) as bar:
        task = bar.add_task("sweep", total=None)

        def progress(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        return work(progress)


def _run_plot(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rig.sweep.plot import plot_store
    from rig.sweep.store import SweepStore

    if args.plot_out is None:
        raise SweepUsageError("--out", "a PNG path for the figure", "nothing (the flag is required)")
    out = Path(args.plot_out)
    if out.exists() and not args.plot_force:
        raise SweepUsageError("--out", "a new file (--force replaces it)", str(out))
    store = SweepStore.open(args.plot_store)
    plot_store(store, out)
    print(f"wrote {out}")
    return 0
