"""Benchmark: main-thread CPU of the parts of an accelerated chunk, in a whole TOB run.

    .venv/bin/python bench/bench_chunk_parts.py [--protocol PATH]

Runs the protocol (default: the quick one, config/protocols/tob-quick.yaml) as ``rig run tob``
does (recording included, no live view) with ``time.thread_time`` accumulators around
``AcceleratedClock._step`` (one 5 ms chunk), ``SimulatedRig.advance`` (the simulated rig)
and ``MotorDriver.poll`` (MOTOR_CMD out), and prints their CPU seconds and microseconds per
call; what ``_step`` spends beyond the other two is the hand-over to the drivers and the
recorder, the drain and the tick hooks. Each accumulator costs about 2 us a call itself
(two ``thread_time`` calls): compare before/after with the same script, back to back.
To measure another checkout, copy this file into its ``bench/`` (it imports the packages of
the checkout it sits in).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _accumulate(cls: type, name: str, totals: dict[str, list[float]]) -> None:
    original: Callable[..., Any] = getattr(cls, name)
    key = f"{cls.__name__}.{name}"
    total = totals.setdefault(key, [0.0, 0.0])
    clock = time.thread_time

    def timed(self: Any, *args: Any, **kwargs: Any) -> Any:
        t0 = clock()
        try:
            return original(self, *args, **kwargs)
        finally:
            total[0] += clock() - t0
            total[1] += 1

    setattr(cls, name, timed)


def main() -> int:
    from drivers.motor import MotorDriver
    from rig.commands.run import TobRunOptions, run_tob
    from rig.session.clock import AcceleratedClock
    from sim.rig.node import SimulatedRig

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol",
                        default=str(ROOT / "config" / "protocols" / "tob-quick.yaml"))
    parser.add_argument("--also", action="append", default=[], metavar="MODULE:CLASS.METHOD",
                        help="one more accumulator (e.g. drivers.chunks:ChunkDecoder.deliver); "
                             "repeatable")
    args = parser.parse_args()
    totals: dict[str, list[float]] = {}
    import importlib

    for spec in args.also:
        module, _, attr = spec.partition(":")
        cls_name, _, method = attr.partition(".")
        _accumulate(getattr(importlib.import_module(module), cls_name), method, totals)
    _accumulate(AcceleratedClock, "_step", totals)
    _accumulate(SimulatedRig, "advance", totals)
    _accumulate(MotorDriver, "poll", totals)
    with tempfile.TemporaryDirectory(prefix="bench_parts_") as tmp:
        main0, wall0 = time.thread_time(), time.perf_counter()
        outcome = run_tob(TobRunOptions(protocol=args.protocol, out=tmp, quiet=True,
                                        live=False, keyboard=False))
        main_cpu, wall = time.thread_time() - main0, time.perf_counter() - wall0
    report: dict[str, Any] = {
        "checkout": str(ROOT),
        "protocol": Path(args.protocol).name,
        "status": outcome.status,
        "duration_sim_s": round(outcome.summary.duration_sim_s, 1),
        "wall_s": round(wall, 2),
        "main_thread_cpu_s": round(main_cpu, 2),
    }
    for key, (cpu, calls) in totals.items():
        report[key] = {"cpu_s": round(cpu, 3), "calls": int(calls),
                       "us_per_call": round(1e6 * cpu / max(calls, 1), 1)}
    print(json.dumps(report, indent=1))
    return 0 if outcome.status == "finished" else 1


if __name__ == "__main__":
    raise SystemExit(main())
