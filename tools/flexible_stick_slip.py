#!/usr/bin/env python3
"""The flexible-shaft simulated rig: stick-slip at low speed and high WOB, gone at high speed.

Writes ``docs/flexible-shaft.md`` and ``docs/figures/flexible-stick-slip.png`` from runs of
``rig.run.shaft_regimes.flexible_shaft_run`` (the simulated rig with ``shaft.kind: flexible``,
driven through the project's session and drivers; speeds from the encoder frames). Run from
the repository root (about 30 s)::

    .venv/bin/python tools/flexible_stick_slip.py
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

STACKS = (0, 4, 8)
SPEEDS_RPM = (5.0, 10.0, 20.0, 30.0, 40.0, 60.0)
FIGURE_CASES = ((8, 10.0), (8, 60.0))
DURATION_S = 10.0
SHOWN_S = 6.0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--doc", default=str(ROOT / "docs" / "flexible-shaft.md"))
    parser.add_argument("--figure", default=str(ROOT / "docs" / "figures" /
                                                "flexible-stick-slip.png"))
    args = parser.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rig.config.sim import load_plant_config
    from rig.run.shaft_regimes import STUCK_RPM, flexible_shaft_run, stick_slip_stats

    start = time.perf_counter()
    plant = load_plant_config()
    runs = {(n, rpm): flexible_shaft_run(n, rpm, DURATION_S, plant=plant)
            for n in STACKS for rpm in SPEEDS_RPM}
    stats = {key: stick_slip_stats(run) for key, run in runs.items()}

    fig, axes = plt.subplots(len(FIGURE_CASES), 1, figsize=(8.0, 5.2), dpi=80, sharex=True)
    for ax, key in zip(axes, FIGURE_CASES):
        run = runs[key]
        t = run.t_s - run.t_s[0]
        sel = t <= SHOWN_S
        ax.plot(t[sel], run.top_rpm[sel], lw=1.0, label="top (motor side) encoder")
        ax.plot(t[sel], run.bottom_rpm[sel], lw=1.0, label="bottom (bit) encoder")
        ax.axhline(0.0, color="k", lw=0.5)
        s = stats[key]
        ax.set_title(f"{run.n_disks} disks (WOB {run.wob_N / 1000:.2f} kN), "
                     f"{run.speed_cmd_rpm:g} rpm commanded: bit stuck "
                     f"{100 * s.stuck_fraction:.0f} % of the time", fontsize=9)
        ax.set_ylabel("speed (rpm)")
        ax.grid(alpha=0.3)
    top = max(float(runs[key].bottom_rpm.max()) for key in FIGURE_CASES)
    axes[0].set_ylim(-3.0, 1.3 * top)
    axes[0].legend(fontsize=8, loc="upper center", ncol=2)
    axes[-1].set_xlabel("time (s) after 8 s of settling")
    fig.tight_layout()
    Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure)
    plt.close(fig)

    p = plant["shaft"]["flexible"]
    lines = [
        "# The flexible-shaft simulated rig: stick-slip and its disappearance",
        "",
        "Made by `python tools/flexible_stick_slip.py` (this page and",
        "`figures/flexible-stick-slip.png` are its output, "
        f"{time.perf_counter() - start:.0f} s). The simulated rig with `shaft.kind: flexible`",
        f"(stiffness {p['stiffness_Nm_per_rad']:g} N m/rad, damping "
        f"{p['damping_Nm_s_per_rad']:g} N m s/rad: assumptions, `config/sim.yaml`) is driven",
        "through the project's session and drivers at each disk stack and commanded speed;",
        f"after 8 s of settling, {DURATION_S:g} s of the top and bottom encoders' speeds are",
        f"kept. Stuck: bottom speed below {STUCK_RPM:g} rpm; stick-slip: the bit stops at least",
        "twice while the top turns (`rig.run.shaft_regimes`). Test:",
        "`tests/test_simrig_regimes.py`.",
        "",
        "![flexible shaft: top and bottom speed](figures/flexible-stick-slip.png)",
        "",
        "Fraction of the time the bit is stuck (stick episodes in brackets):",
        "",
        "| disks (WOB) | " + " | ".join(f"{rpm:g} rpm" for rpm in SPEEDS_RPM) + " |",
        "|---|" + "---|" * len(SPEEDS_RPM),
    ]
    for n in STACKS:
        wob = runs[(n, SPEEDS_RPM[0])].wob_N
        lines.append(f"| {n} ({wob / 1000:.2f} kN) | " + " | ".join(
            f"{stats[(n, rpm)].stuck_fraction:.2f} ({stats[(n, rpm)].stick_episodes})"
            for rpm in SPEEDS_RPM) + " |")
    lines += [
        "",
        "What makes the regimes (the rig's configuration of the one plant, README \"The",
        "simulated rig: what it integrates\": `sim.model`'s equations and step, dead weight, the",
        "motor as a driven top, the named term on): a speed-controlled motor",
        "turns the top, the shaft twists, the BHA (with its disks) turns the bit against the",
        "bit-rock law (`sim.model._kernel_bitrock`). Above the wear-flat capacity (1.10 kN) the",
        "law's cutting-face friction term makes the torque fall with speed up to about 17 rpm",
        "(an assumption, `config/sim.yaml`): a falling torque-speed curve feeds the torsional",
        "mode, the bit sticks, the shaft winds up until the static torque is exceeded, and the",
        "bit slips past the top speed. At higher speed the curve rises and the oscillation",
        "dies out; below 1.10 kN (0 disks) the torque does not depend on speed and there is no",
        "stick-slip at any speed. The boundary between the regimes therefore follows from the",
        "assumed characteristic, and is not a prediction about the real rig.",
        "",
    ]
    Path(args.doc).write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {args.doc} and {args.figure} ({time.perf_counter() - start:.0f} s)",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
