"""Benchmark: the TOB experiment on the built-in simulated rig, accelerated, recording included.

    .venv/bin/python bench/bench_tob.py [--protocol PATH] [--no-live] [--keep DIR]

Runs the protocol (default: the full default protocol, config/protocols/tob.yaml) exactly as
``rig run tob`` does (every device at its nominal rate, MCAP recording, results, plot, and the
.rrd live view unless --no-live) and prints simulated duration, wall time and their ratio
(the issue asks for >= 20x real time on a 2-core machine), plus frames per wall second, and
the CPU time of the process (all threads) and of the main thread (simulated rig, bus, drivers,
plan; the recorder and live view write from their own threads) with their ratios, and the CPU
time of the recorder's writer process (``rig run`` encodes and writes the recording there): on
a machine shared with other work the wall time says little, the load average is printed beside
it.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    from rig.commands.run import TobRunOptions, run_tob
    from rig.recording.reader import open_recording

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol", default=str(ROOT / "config" / "protocols" / "tob.yaml"))
    parser.add_argument("--no-live", action="store_true", help="without the .rrd live view")
    parser.add_argument("--keep", metavar="DIR", help="write the recording here (kept)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_tob_") as tmp:
        out = Path(args.keep) if args.keep else Path(tmp)
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        main0 = time.thread_time()
        children0 = _children_cpu_s()
        outcome = run_tob(TobRunOptions(protocol=args.protocol, out=str(out), quiet=True,
                                        live=False if args.no_live else None,
                                        keyboard=False))
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0  # every thread of this process (recorder included)
        main_cpu = time.thread_time() - main0  # the runner's thread: sim, bus, drivers, plan
        writer_cpu = _children_cpu_s() - children0  # the recorder's writer process (ended)
        with open_recording(outcome.recording) as rec:
            frames = rec.frame_count()
        size = outcome.recording.stat().st_size
        sim_s = outcome.summary.duration_sim_s
        report = {
            "protocol": str(Path(args.protocol).name),
            "status": outcome.status,
            "steps": outcome.summary.steps,
            "settled": outcome.summary.settled,
            "duration_sim_s": round(sim_s, 1),
            "wall_s": round(wall, 1),
            "runner_wall_s": round(outcome.summary.wall_s, 1),
            "ratio_realtime": round(sim_s / wall, 1),
            "cpu_s": round(cpu, 1),
            "ratio_cpu": round(sim_s / cpu, 1),
            "main_thread_cpu_s": round(main_cpu, 1),
            "writer_process_cpu_s": round(writer_cpu, 1),
            "ratio_main_thread_cpu": round(sim_s / main_cpu, 1),
            "load_average_1min": round(os.getloadavg()[0], 1),
            "frames": frames,
            "frames_per_wall_s": round(frames / wall),
            "recording_MB": round(size / 1e6, 1),
            "live_view": not args.no_live,
        }
        print(json.dumps(report, indent=1))
        ok = outcome.status == "finished" and report["ratio_realtime"] >= 20.0
        if not ok:
            print("bench_tob: below the target (finished and >= 20x real time)", file=sys.stderr)
        return 0 if ok else 1


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


if __name__ == "__main__":
    sys.exit(main())
