"""Stick and bounce fractions at the seed's points 2 and 3 for several time steps (issue 14).

    .venv/bin/python tools/stick_bounce_convergence.py [--dts 0.01,0.005,0.0025]
        [--durations 2000,40000] [--perturb 0.01]

Prints a Markdown table: for each point, duration and dt, the stick and bounce fractions of
``simulate`` (fractions of the run's time), the stick fraction of the last half of the run,
the fraction of that half with |phi'| < 1e-5 omega0 (an independent check of stick from the
sampled phi', every step; runs of at most 1e6 steps) and the wall time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

POINTS = {"2": (9.170, 1.401), "3": (2.934, 1.099)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dts", default="0.01,0.005,0.0025")
    parser.add_argument("--durations", default="2000,40000")
    parser.add_argument("--points", default="2,3")
    parser.add_argument("--perturb", type=float, default=0.01)
    args = parser.parse_args()
    from rig.config.model import load_model
    from sim.model.simulate import simulate

    model = load_model().dimensionless()
    print("| point | T | dt | stick_fraction | bounce_fraction | stick, 2nd half "
          "| abs(phi') < 1e-5 omega0, 2nd half | wall s |")
    print("|---|---|---|---|---|---|---|---|")
    for name in args.points.split(","):
        omega0, v = POINTS[name]
        for duration in (float(d) for d in args.durations.split(",")):
            for dt in (float(d) for d in args.dts.split(",")):
                t0 = time.perf_counter()
                dense = duration / dt <= 1_000_000  # every step sampled (memory)
                r = simulate(model, omega0, v, duration, dt=dt, perturb=args.perturb,
                             sample_dt=dt if dense else 10.0)
                wall = time.perf_counter() - t0
                half = r.tau >= duration / 2
                if dense:
                    below = f"{np.mean(np.abs(r.phid[half]) < 1e-5 * omega0):.4f}"
                    stick_half = f"{r.stick[half].mean():.4f}"
                else:
                    below = stick_half = "-"
                print(f"| {name} ({omega0}, {v}) | {duration:g} | {dt:g} | "
                      f"{r.stick_fraction:.4f} | {r.bounce_fraction:.4f} | "
                      f"{stick_half} | {below} | {wall:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
