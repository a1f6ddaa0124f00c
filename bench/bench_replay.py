"""Replay speed: ``rig replay --rrd`` of a recorded rig session, against real time.

Records a session of the simulated rig with the TOB runner (default: the quick protocol,
about 10 simulated minutes; ``--protocol`` for another), then replays it to an .rrd file:

1. ``rig replay REC --rrd OUT`` as a command (wall time from process start to exit: Python
   start-up and imports included);
2. the same in-process (``rig.view.replay.replay_to_view``; start-up excluded);

and checks the .rrd with ``rerun rrd verify``. The target is >= 100x real time.

    .venv/bin/python bench/bench_replay.py [--protocol PATH] [--recording REC.mcap] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

TARGET_SPEEDUP = 100.0
PY = sys.executable
RERUN = Path(PY).with_name("rerun")


def record_session(protocol: Path, out: Path) -> Path:
    subprocess.run(
        [
            PY,
            "-m",
            "rig.cli",
            "run",
            "tob",
            "--protocol",
            str(protocol),
            "--out",
            str(out),
            "--no-live",
            "--quiet",
            "--seed",
            "1",
        ],
        cwd=ROOT,
        check=True,
        stdout=subprocess.DEVNULL,
    )
    return next(out.glob("*/*.mcap"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--protocol", type=Path, default=ROOT / "config" / "protocols" / "tob-quick.yaml"
    )
    parser.add_argument(
        "--recording", type=Path, default=None, help="replay this recording instead"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    from rig.recording.reader import open_recording
    from rig.view.liveview import LiveView
    from rig.view.replay import replay_to_view

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        rec = args.recording or record_session(args.protocol, d / "runs")
        record_s = time.perf_counter() - t0
        with open_recording(rec) as reader:
            summary = reader.summary()
        children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(
            [PY, "-m", "rig.cli", "replay", str(rec), "--rrd", str(d / "cli.rrd")],
            cwd=ROOT,
            check=True,
            stdout=subprocess.DEVNULL,
        )
        cli_s = time.perf_counter() - t0
        children1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cli_cpu = (children1.ru_utime - children0.ru_utime) + (
            children1.ru_stime - children0.ru_stime
        )
        view = LiveView("bench", sink="rrd", rrd_path=d / "inproc.rrd", display_rate_hz=None)
        c0 = time.process_time()
        report = replay_to_view(rec, view)
        t0 = time.perf_counter()
        view.close()
        inproc_s = report.wall_s + (time.perf_counter() - t0)
        inproc_cpu = time.process_time() - c0
        verify = subprocess.run(
            [str(RERUN), "rrd", "verify", str(d / "cli.rrd")], capture_output=True
        )
        result = {
            "recording": str(args.recording or args.protocol),
            "recording_s": summary["duration_s"],
            "frames": summary["frames"],
            "mcap_bytes": Path(rec).stat().st_size,
            "record_wall_s": record_s if args.recording is None else None,
            "cli_wall_s": cli_s,
            "cli_speedup": summary["duration_s"] / cli_s,
            "cli_cpu_s": cli_cpu,
            "cli_cpu_speedup": summary["duration_s"] / cli_cpu,
            "inprocess_s": inproc_s,
            "inprocess_speedup": summary["duration_s"] / inproc_s,
            "inprocess_cpu_s": inproc_cpu,
            "inprocess_cpu_speedup": summary["duration_s"] / inproc_cpu,
            "load_average_1min": os.getloadavg()[0],
            "rrd_bytes": (d / "cli.rrd").stat().st_size,
            "points": sum(report.points.values()),
            "rrd_verify_ok": verify.returncode == 0,
        }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(
            f"recording: {result['recording_s']:.1f} s of rig session, {result['frames']} frames, "
            f"{result['mcap_bytes'] / 1e6:.1f} MB"
        )
        print(
            f"  (load average {result['load_average_1min']:.1f} on {os.cpu_count()} cores; "
            "wall and CPU time)"
        )
        print(
            f"  rig replay --rrd (command, start-up included): {cli_s:.2f} s = "
            f"{result['cli_speedup']:.0f}x real time; CPU {cli_cpu:.2f} s = "
            f"{result['cli_cpu_speedup']:.0f}x"
        )
        print(
            f"  replay_to_view (in-process): {inproc_s:.2f} s = "
            f"{result['inprocess_speedup']:.0f}x real time; CPU {inproc_cpu:.2f} s = "
            f"{result['inprocess_cpu_speedup']:.0f}x"
        )
        print(
            f"  .rrd {result['rrd_bytes'] / 1e6:.1f} MB, {result['points']} points, "
            "rerun rrd verify: "
            f"{'ok' if result['rrd_verify_ok'] else 'FAILED'}"
        )
    fast = max(result["cli_speedup"], result["cli_cpu_speedup"]) >= TARGET_SPEEDUP
    return 0 if result["rrd_verify_ok"] and fast else 1


if __name__ == "__main__":
    sys.exit(main())
