"""Benchmark: instructions per frame of the drivers' per-frame path, counted by callgrind.

    .venv/bin/python bench/bench_driver_instructions.py [--frames N] [--against CHECKOUT]

The per-frame path of a real bus (``DriverSet.on_message_received``, the rig's bus mix of
``bench_drivers.py``) run under ``valgrind --tool=callgrind`` twice, with one and with two
passes over the same frames (a fresh ``DriverSet`` each): the difference of the two totals is
one pass, whatever the start-up costs. The two run side by side, with ``PYTHONHASHSEED=0``:
without it the dicts' layouts moved the count a frame by 3 and 6 % between two runs of one
commit, with it by up to 2 % over 7 runs (objects' addresses still vary): compare versions
over several runs each.
Instruction counts do not move with the machine's speed, which on a shared machine moves more
than a change of a few per cent: two versions are compared by their counts (``--against``
another checkout: a ``git worktree`` of another commit; its ``bench/bench_drivers.py`` makes
the frames). Needs valgrind (Debian's package); skipped without it (exit 0).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# run in the child under callgrind: frames from <checkout>/bench/bench_drivers.py, warm-up,
# then <passes> passes of DriverSet.on_message_received over them
CHILD = """
import sys
root, n, passes = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
sys.path[:0] = [root, root + "/bench"]
import bench_drivers as bench
from rig.config.rig import load_rig_config
config = load_rig_config()
db = config.load_dbc()
frames = bench.rig_frames(db, n)
bench.bench_driverset(db, config.raw, frames[:2000])
for _ in range(passes):
    bench.bench_driverset(db, config.raw, frames)
"""


def instructions(checkout: Path, n_frames: int, passes: int) -> int:
    """callgrind's total instruction count of the child on ``checkout``."""
    with tempfile.TemporaryDirectory(prefix="bench_instr_") as tmp:
        script = Path(tmp) / "child.py"
        script.write_text(CHILD)
        # a fixed hash seed: dict and set layouts (and so the counts) the same every run
        env = dict(os.environ, PYTHONPATH=str(checkout), PYTHONHASHSEED="0")
        done = subprocess.run(
            ["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/out",
             sys.executable, str(script), str(checkout), str(n_frames), str(passes)],
            cwd=checkout, env=env, capture_output=True, text=True, check=False)
        found = re.search(r"Collected : (\d+)", done.stderr)
        if done.returncode != 0 or found is None:
            raise SystemExit(f"bench_driver_instructions: callgrind on {checkout} failed "
                             f"(exit {done.returncode}): {done.stderr[-2000:]}")
        return int(found.group(1))


def per_frame(checkout: Path, n_frames: int) -> float:
    """One pass's instructions a frame (the two runs side by side: one on each core)."""
    with ThreadPoolExecutor(2) as pool:
        two, one = pool.map(lambda passes: instructions(checkout, n_frames, passes), (2, 1))
    return (two - one) / n_frames


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000, help="frames a pass (default 20000)")
    parser.add_argument("--against", metavar="CHECKOUT",
                        help="another checkout (a git worktree) to count the same way")
    args = parser.parse_args(argv)
    if shutil.which("valgrind") is None:  # (skipped, not failed: `make bench` runs them all)
        print("bench_driver_instructions: skipped, valgrind not found (apt install valgrind)",
              file=sys.stderr)
        return 0
    if args.frames < 1000:
        print(f"bench_driver_instructions: --frames: expected >= 1000, got {args.frames}",
              file=sys.stderr)
        return 2
    checkouts = [ROOT]
    if args.against:
        other = Path(args.against).resolve()
        if not (other / "bench" / "bench_drivers.py").is_file():
            print(f"bench_driver_instructions: --against {args.against}: expected a checkout "
                  f"with bench/bench_drivers.py, found none", file=sys.stderr)
            return 2
        checkouts.append(other)
    counts = {str(c): per_frame(c, args.frames) for c in checkouts}
    for checkout, count in counts.items():
        print(f"{checkout}: {count:,.0f} instructions a frame (DriverSet.on_message_received, "
              f"{args.frames} frames a pass)")
    if len(counts) == 2:
        this, other_count = counts.values()
        print(f"this checkout / the other: {this / other_count:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
