"""``rig sweep`` throughput: local process pool (1 and 2 workers), Dask LocalCluster, and a
real Dask scheduler with two ``dask worker`` processes on 127.0.0.1, on the same grid.

    .venv/bin/python bench/bench_sweep.py [--omega0 2:11:10] [--v 0.4:1.4:6] [--duration 2000]
                                          [--repeat 2] [--json]

Each run is ``rig sweep ... --json`` in this process, the best of ``--repeat`` (start-up of the pool or the cluster
included in its wall time; the kernel is compiled before). Reported per run: wall time,
points/s, the compute time per point measured inside the tasks, and the overhead per point:
(wall x workers - compute) / points, as a fraction of the compute time per point (it contains
the start-up of the pool and the idle tail of the last blocks, so it is an upper bound on the
scheduling overhead). Targets (issue 16): overhead under Dask below 5 % of the simulation
time; 2 workers at least 1.8x 1 worker on a 2-core machine; the projected time of a
100 x 100 map at this T.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rig.cli import main as rig_main  # noqa: E402


def _sweep(argv: list[str]) -> dict[str, Any]:
    out = io.StringIO()
    start = time.perf_counter()
    with contextlib.redirect_stdout(out):
        assert rig_main(["sweep", *argv, "--json"]) == 0
    report = json.loads(out.getvalue())
    report["process_wall_s"] = time.perf_counter() - start
    return report


@contextlib.contextmanager
def _dask_cluster(folder: Path) -> Any:
    import distributed

    info = folder / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "cwd": folder}
    procs = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(info)], **quiet)]
    try:
        while not (info.exists() and info.stat().st_size):
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        for k in range(2):
            procs.append(subprocess.Popen([*dask, "worker", address, "--nthreads", "1",
                                           "--no-nanny", "--no-dashboard", "--name", f"w{k}",
                                           "--local-directory", str(folder)], **quiet))
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield address
        with distributed.Client(address, timeout=30) as client:
            client.shutdown()
    finally:
        for proc in procs:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--omega0", default="2:11:10")
    parser.add_argument("--v", default="0.4:1.4:6")
    parser.add_argument("--duration", default="2000")
    parser.add_argument("--repeat", type=int, default=2, help="runs per executor, best kept")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    grid = ["--omega0", args.omega0, "--v", args.v, "--duration", args.duration]
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        base = Path(tmp)
        _sweep(["--omega0", "6", "--v", "0.4", "--duration", "10", "--workers", "1",
                "--out", str(base / "warm")])  # compile the kernel outside the timings
        runs = [("process pool, 1 worker", ["--workers", "1"]),
                ("process pool, 2 workers", ["--workers", "2"]),
                ("dask local:2", ["--scheduler", "local:2"])]
        def best(name: str, flags: list[str]) -> dict[str, Any]:
            tries = [_sweep([*grid, *flags, "--out", str(base / f"{name}-{k}")])
                     for k in range(max(1, args.repeat))]
            return {"run": name, **min(tries, key=lambda r: r["wall_s"]),
                    "walls_s": [r["wall_s"] for r in tries]}

        for name, flags in runs:
            rows.append(best(name, flags))
        dask_dir = base / "dask"
        dask_dir.mkdir()
        with _dask_cluster(dask_dir) as address:
            rows.append(best("dask scheduler + 2 workers", ["--scheduler", address]))
    one = rows[0]["points_per_s"]
    for row in rows:
        per_point = row["compute_s_per_point"]
        overhead = (row["wall_s"] * row["workers"] - row["compute_s"]) / row["points"]
        row["overhead_s_per_point"] = round(overhead, 5)
        row["overhead_fraction"] = round(overhead / per_point, 4)
        row["speedup_vs_1"] = round(row["points_per_s"] / one, 3)
        row["projected_100x100_h"] = round(10_000 / row["points_per_s"] / 3600, 3)
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        print()
        return 0
    print(f"grid omega0 {args.omega0} x v {args.v}, T = {args.duration}: "
          f"{rows[0]['points']} points, {rows[0]['blocks']} blocks (2 workers: "
          f"{rows[1]['blocks']} blocks of {rows[1]['block_points']})")
    print(f"{'run':<28} {'wall s':>7} {'pts/s':>7} {'x1':>5} {'compute/pt':>10} "
          f"{'overhead':>9} {'100x100 h':>9}")
    for r in rows:
        print(f"{r['run']:<28} {r['wall_s']:>7.2f} {r['points_per_s']:>7.2f} "
              f"{r['speedup_vs_1']:>5.2f} {r['compute_s_per_point']:>10.4f} "
              f"{100 * r['overhead_fraction']:>8.1f}% {r['projected_100x100_h']:>9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
