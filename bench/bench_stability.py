"""Benchmark of the stability chart: time of a 200 x 200 chart, agreement with converged roots.

    .venv/bin/python bench/bench_stability.py [--size 200] [--repeat 3] [--workers 2]
                                              [--blades-deg A,B,...] [--json]

1. The chart (``sim.model.stability.stability_chart``, default process pool) over the CLI's
   default window omega0 0.5..12 x v 0..2 for the Table 1 model (4 uniform blades), timed
   wall-clock including the pool start-up; best and median of ``--repeat`` runs.
2. The reference: at every grid point its own collocation eigenvalues with 1.5 times the
   chart's first-pass nodes plus 6, all of the 8 rightmost Newton-polished,
   no neighbour seeding; its convergence is checked on a random sample of points against
   ``rightmost_roots`` with twice its converged node count (2 default_nodes).
3. Agreement of the stable/unstable classification (target >= 99.5 %) and the largest
   difference of the abscissa.
4. The rightmost roots at the seed's three points of Fig. 3.

Numbers depend on the machine's load: the load average is printed beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.config.model import load_model
from sim.model.stability import (
    LinearModel,
    _abscissa_batch,
    chart_nodes,
    default_nodes,
    rightmost_roots,
    stability_chart,
)

SEED_POINTS = ((7.336, 0.6417), (9.170, 1.401), (2.934, 1.099))


def reference_rows(model: LinearModel, omega0: np.ndarray, v_rows: np.ndarray) -> np.ndarray:
    """Reference abscissa (1.5 chart_nodes + 6 nodes per column, polished) on a block of rows."""
    out = np.empty((v_rows.size, omega0.size))
    for j, w in enumerate(omega0):
        nodes = int(1.5 * chart_nodes(model, float(w))) + 6
        a, _, trusted = _abscissa_batch(model, np.full(v_rows.size, w), v_rows, nodes)
        if not trusted.all():
            raise RuntimeError(f"reference not converged at omega0={w}")
        out[:, j] = a
    return out


def reference_chart(model: LinearModel, omega0: np.ndarray, v: np.ndarray,
                    workers: int) -> np.ndarray:
    blocks = np.array_split(np.arange(v.size), 8 * workers)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        parts = pool.map(reference_rows, [model] * len(blocks), [omega0] * len(blocks),
                         [v[b] for b in blocks])
        return np.vstack(list(parts))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=200)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    parser.add_argument("--samples", type=int, default=200,
                        help="points where the reference is checked with twice the nodes")
    parser.add_argument("--blades-deg", default=None,
                        help="blade angles in degrees (default: the model's 4 uniform blades)")
    parser.add_argument("--timing-only", action="store_true",
                        help="only time the chart (no reference, no agreement)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    physical = load_model()
    if args.blades_deg:
        physical = physical.with_blades([float(a) for a in args.blades_deg.split(",")])
    model = LinearModel.from_params(physical.dimensionless())
    omega0 = np.linspace(0.5, 12.0, args.size)
    v = np.linspace(0.0, 2.0, args.size)
    load_before = os.getloadavg()

    times = []
    chart = None
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        chart = stability_chart(model, omega0, v, workers=args.workers)
        times.append(time.perf_counter() - t0)
    assert chart is not None
    cpu0 = time.process_time()
    single = stability_chart(model, omega0, v, workers=1)
    single_cpu = time.process_time() - cpu0
    assert np.array_equal(single.stable, chart.stable)
    if args.timing_only:
        print(f"chart {args.size} x {args.size}: {args.workers} workers wall "
              f"{', '.join(f'{t:.2f}' for t in times)} s; one process {single_cpu:.2f} s CPU; "
              f"load average {load_before[0]:.2f} -> {os.getloadavg()[0]:.2f}")
        return 0

    t0 = time.perf_counter()
    ref = reference_chart(model, omega0, v, args.workers)
    ref_time = time.perf_counter() - t0

    rng = np.random.default_rng(0)
    check = []
    for _ in range(args.samples):
        i, j = rng.integers(v.size), rng.integers(omega0.size)
        nodes = 2 * default_nodes(model, float(omega0[j]))
        a2 = rightmost_roots(model, float(omega0[j]), float(v[i]), n_roots=2, nodes=nodes)[0].re
        check.append(abs(a2 - ref[i, j]))

    agree = (chart.abscissa < 0) == (ref < 0)
    seed = []
    for w, vv in SEED_POINTS:
        roots = rightmost_roots(model, w, vv, n_roots=6)
        seed.append({"omega0": w, "v": vv, "stable": roots[0].re < 0,
                     "roots": [r.as_dict() for r in roots[:3]]})
    result = {
        "grid": [args.size, args.size],
        "blade_angles_deg": [float(np.degrees(a)) for a in model.blade_angles_rad],
        "window": {"omega0": [0.5, 12.0], "v": [0.0, 2.0]},
        "workers": args.workers,
        "chart_seconds": times,
        "chart_seconds_best": min(times),
        "chart_seconds_median": statistics.median(times),
        "single_process_cpu_seconds": single_cpu,
        "points_redone": chart.redone_points,
        "agreement": float(agree.mean()),
        "disagreeing_points": int((~agree).sum()),
        "max_abscissa_difference": float(np.max(np.abs(chart.abscissa - ref))),
        "stable_fraction": float((ref < 0).mean()),
        "reference_seconds": ref_time,
        "reference_check_max_difference": float(max(check)),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "seed_points": seed,
    }
    if args.json:
        json.dump(result, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    blades = ",".join(f"{np.degrees(a):g}" for a in model.blade_angles_rad)
    print(f"stability chart {args.size} x {args.size}, omega0 0.5..12, v 0..2, blades {blades} deg, "
          f"{args.workers} workers (load average {load_before[0]:.2f} before, "
          f"{result['load_average_after'][0]:.2f} after)")
    print(f"  chart time: best {min(times):.2f} s, median {statistics.median(times):.2f} s "
          f"(runs {', '.join(f'{t:.2f}' for t in times)}); target <= 5 s")
    print(f"  the same chart in one process: {single_cpu:.2f} s of CPU time")
    print(f"  agreement with converged roots: {100 * agree.mean():.3f} % "
          f"({int((~agree).sum())} of {agree.size} points differ); target >= 99.5 %")
    print(f"  max |abscissa - reference| {result['max_abscissa_difference']:.2e}; "
          f"points redone with more nodes {chart.redone_points}")
    print(f"  reference: {ref_time:.1f} s; its check with twice the nodes at {args.samples} "
          f"points: max difference {result['reference_check_max_difference']:.2e}")
    for k, s in enumerate(seed, 1):
        verdict = "stable" if s["stable"] else "UNSTABLE"
        print(f"  seed point {k} (omega0={s['omega0']}, v={s['v']}): {verdict}")
        for r in s["roots"]:
            print(f"      {r['re']:+.8f} {r['im']:+.8f}i   residual {r['residual']:.1e}")
    return 0 if agree.mean() >= 0.995 else 1


if __name__ == "__main__":
    sys.exit(main())
