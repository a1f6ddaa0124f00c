"""``rig simulate``: time histories of the drill-string model (dimensionless time).

    rig simulate --omega0 W --v V --duration T [--model PATH] [--blades-deg A,B,...]
                 [--dt H] [--perturb P] [--out FILE.csv] [--json]

Starts from steady drilling at (omega0, v) with the bit speed kicked to omega0 (1 + P) (or the
string twisted by ``--twist``), and
integrates the nonlinear model of ``sim.model.simulate`` (stick-slip and bit-bounce included).
``--json`` prints ``{"duration", "samples", "stick_fraction", "bounce_fraction",
"amplitude_first", "amplitude_last"}``; the amplitudes are half the peak-to-peak of
phi'/omega0 over the first and the last 10 % of the run. ``--out`` writes the sampled time
histories as CSV with a header.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from rig.errors import RigError

LONG_RUN_STEPS = 1_000_000  # show a progress bar from this many steps on


class SimulateUsageError(RigError, ValueError):
    """A flag of ``rig simulate`` has a bad value (one line: flag, expected, found)."""

    def __init__(self, flag: str, expected: str, found: object) -> None:
        super().__init__(f"{flag}: expected {expected}, found {found!r}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--omega0", metavar="W", help="dimensionless top speed (required)")
    parser.add_argument("--v", metavar="V", help="dimensionless v = v0/omega0 (required)")
    parser.add_argument("--duration", metavar="T", help="dimensionless duration (required)")
    parser.add_argument("--model", metavar="PATH", default=None,
                        help="model parameter file (default config/models/nandakumar2013.yaml)")
    parser.add_argument("--blades-deg", metavar="A,B,...", default=None,
                        help="blade angles in degrees, summing to 360 (default: the model's)")
    parser.add_argument("--dt", metavar="H", default=None,
                        help="fixed time step (default 0.005)")
    parser.add_argument("--perturb", metavar="P", default=None,
                        help="initial bit-speed kick: phi'(0) = omega0 (1 + P) (default 0.01, "
                        "or 0 with --twist)")
    parser.add_argument("--twist", metavar="RAD", default=None,
                        help="initial extra twist of the string: the top turned by RAD at "
                        "tau = 0 (a smooth start: the bit's speed stays continuous)")
    parser.add_argument("--sample-dt", metavar="S", default=None,
                        help="time between CSV samples (default: every step, at most 200000)")
    parser.add_argument("--out", metavar="FILE.csv", default=None,
                        help="write the time histories as CSV")
    parser.add_argument("--force", action="store_true", help="replace an existing --out file")
    parser.add_argument("--json", action="store_true", help="print the JSON summary only")


def _number(flag: str, text: str | None, expected: str, positive: bool = False,
            required: bool = False) -> float | None:
    if text is None:
        if required:
            raise SimulateUsageError(flag, expected, "nothing (the flag is required)")
        return None
    try:
        value = float(text)
    except ValueError:
        raise SimulateUsageError(flag, expected, text) from None
    if not math.isfinite(value) or (positive and value <= 0):
        raise SimulateUsageError(flag, expected, text)
    return value


def run(args: argparse.Namespace) -> int:
    omega0 = _number("--omega0", args.omega0, "a number > 0", positive=True, required=True)
    v = _number("--v", args.v, "a number >= 0", required=True)
    duration = _number("--duration", args.duration, "a time > 0", positive=True, required=True)
    dt = _number("--dt", args.dt, "a step > 0", positive=True)
    twist = _number("--twist", args.twist, "an angle in rad")
    perturb_text = args.perturb if args.perturb is not None else ("0" if twist else "0.01")
    perturb = _number("--perturb", perturb_text, "a number (relative bit-speed kick)")
    sample_dt = _number("--sample-dt", args.sample_dt, "a time > 0", positive=True)
    assert omega0 is not None and v is not None and duration is not None and perturb is not None
    if v < 0:
        raise SimulateUsageError("--v", "a number >= 0", args.v)
    if perturb <= -1.0:
        raise SimulateUsageError("--perturb", "a number > -1 (the bit must start moving)",
                                 args.perturb)

    from rig.config.model import load_model
    from sim.model.params import parse_blade_angles_deg, to_physical
    from sim.model.simulate import DEFAULT_DT, MAX_DT, kernel_ready, simulate

    if args.out is not None:  # refused before the (long) simulation, written only at its end
        from rig.commands.flags import suffix
        from rig.output import check_output

        suffix("--out", args.out, (".csv",), "a CSV file name")
        check_output(args.out, force=args.force, inputs=[p for p in (args.model,) if p])
    step = DEFAULT_DT if dt is None else dt
    if step > MAX_DT:
        raise SimulateUsageError("--dt", f"a step in (0, {MAX_DT:g}]", args.dt)
    if duration / step > 5e9:
        raise SimulateUsageError("--dt", f"a step giving at most 5e9 steps over {duration}",
                                 args.dt)
    physical = load_model(args.model)
    if args.blades_deg is not None:
        physical = physical.with_blades(
            [math.degrees(a) for a in parse_blade_angles_deg(args.blades_deg)])
    model = physical.dimensionless()

    if not kernel_ready():
        print("rig simulate: compiling the simulation kernel (first run only, about 30 s)",
              file=sys.stderr)
    nsteps = round(duration / step)
    kick: float | tuple[float, ...] = perturb
    if twist:
        kick = (0.0, 0.0, 0.0, perturb * omega0, twist)
    kwargs: dict[str, Any] = {"dt": step, "perturb": kick, "sample_dt": sample_dt}
    if args.json or nsteps < LONG_RUN_STEPS:
        result = simulate(model, omega0, v, duration, **kwargs)
    else:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        with Progress(TextColumn("simulating"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                      TimeRemainingColumn(), console=Console(stderr=True), transient=True) as bar:
            task = bar.add_task("simulate", total=1.0)
            result = simulate(model, omega0, v, duration,
                              progress=lambda f: bar.update(task, completed=f), **kwargs)

    if args.out is not None:
        from rig.output import atomic_output

        with atomic_output(args.out, force=args.force,
                           inputs=[p for p in (args.model,) if p]) as tmp:
            result.write_csv(tmp)

    summary = result.summary()
    if args.json:
        print(json.dumps(summary))
        return 0
    op = to_physical(physical, omega0, v)
    print(f"omega0 = {omega0:g}, v = {v:g}  ({op.rpm:.1f} rpm, WOB {op.wob_kN:.2f} kN, "
          f"ROP {op.rop_m_per_h:.2f} m/h, {op.depth_of_cut_mm_per_rev:.3f} mm/rev); "
          f"{model.n} blades")
    print(f"duration {summary['duration']:g} in {result.steps} steps of {step:g}; "
          f"{summary['samples']} samples")
    print(f"stick fraction  {summary['stick_fraction']:.4f}")
    print(f"bounce fraction {summary['bounce_fraction']:.4f}")
    print(f"amplitude of phi'/omega0: first 10 % {summary['amplitude_first']:.4g}, "
          f"last 10 % {summary['amplitude_last']:.4g}")
    if args.out is not None:
        print(f"time histories written to {args.out}", file=sys.stderr)
    return 0
