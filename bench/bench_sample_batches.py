"""Writing decoded sample batches: the Python path against the compiled one (same bytes).

Batches as the compiled chunk decoder hands them over (``SampleBatch.from_rows``, one device
type, realistic values: times in s, forces around kN, a few decimals of noise), written by
:class:`rig.recording.file_writer.SessionFileWriter.write_samples` (JSON encoding, log times,
MCAP Message records into the open chunk, chunks compressed when full) into a temporary file,
once with ``compiled_samples = False`` (``(formats % row).encode()`` per sample and
``_ChunkAppender.add_many``) and once compiled; thread CPU time per sample, best of a few
repeats (alternating), and a check that both files are the same bytes (before the
summary, which holds the time of the finish).

    .venv/bin/python bench/bench_sample_batches.py [--rows N] [--batches N] [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _batches(kind: int, rows: int, count: int) -> list[object]:
    import numpy as np

    from drivers import SampleBatch
    from drivers.chunks import COLUMNS, K_ENC, K_FZMZ
    from drivers.devices import DynamometerSample, EncoderSample

    cls = {K_FZMZ: DynamometerSample, K_ENC: EncoderSample}[kind]
    layout = COLUMNS[kind]
    rng = np.random.default_rng(1)
    out: list[object] = []
    for b in range(count):
        t = 10.0 + (b * rows + np.arange(rows)) * 1e-3
        floats = np.empty((6, rows))
        floats[0] = t
        floats[1] = t + 2.5e-4
        floats[2:] = np.round(rng.normal(0, 1, (4, rows)) * [[30], [30], [2000], [40]], 4)
        ints = np.zeros((4, rows), dtype=np.int64)
        ints[0] = (b * rows + np.arange(rows)) & 0xFFFF
        out.append(SampleBatch.from_rows(cls, floats, ints, layout))
    return out


def _write(batches: list[object], compiled: bool, path: Path) -> tuple[float, bytes]:
    """Thread CPU time of writing ``batches``, and the file's bytes then (all but the
    summary, which holds the time of the finish)."""
    from rig.recording.file_writer import RecorderStats, SessionFileWriter

    with open(path, "wb") as file:
        writer = SessionFileWriter(file, 1_800_000_000_000_000_000, RecorderStats())
        writer.compiled_samples = compiled
        writer.start({}, [], 1 << 20, 0)
        cpu0 = time.thread_time()
        for batch in batches:
            writer.write_samples({"dev": [batch]})
        writer.flush()
        cpu = time.thread_time() - cpu0
        file.flush()
        data = path.read_bytes()
        writer.finish()
    return cpu, data


def main() -> int:
    from drivers.chunks import K_ENC, K_FZMZ

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=1000)
    parser.add_argument("--batches", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    report: dict[str, object] = {"rows": args.rows, "batches": args.batches}
    with tempfile.TemporaryDirectory() as tmp:
        for name, kind in (("dynamometer", K_FZMZ), ("encoder", K_ENC)):
            batches = _batches(kind, args.rows, args.batches)
            _write(batches[:2], True, Path(tmp) / "warm.mcap")  # numba: load or compile
            best = {False: float("inf"), True: float("inf")}
            files = {}
            for _ in range(args.repeats):  # alternating
                for compiled in (False, True):
                    cpu, files[compiled] = _write(batches, compiled, Path(tmp) / "b.mcap")
                    best[compiled] = min(best[compiled], cpu)
            same = files[False] == files[True]
            n = args.rows * args.batches
            report[name] = {
                "python_us_per_sample": round(best[False] / n * 1e6, 3),
                "compiled_us_per_sample": round(best[True] / n * 1e6, 3),
                "speedup": round(best[False] / best[True], 1),
                "same_bytes": same,
            }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
