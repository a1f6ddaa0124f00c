"""``rig sim``: the simulated rig as a node on a bus.

    rig sim --bus socketcan:vcan0 --realtime            # for other processes (rig run tob --bus ...)
    rig sim --bus virtual:demo --duration 10 --fault torque_spike@5

Accelerated mode (the default) sends every frame as fast as it can, stamped with simulated
time; ``--realtime`` paces the frames to the wall clock and prints the p99 lateness of frames
against their schedule at the end. Ctrl-C stops cleanly (the summary is still printed).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

CHUNK_S = 0.005  # accelerated mode advances the plant in 5 ms chunks, like rig.session


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bus", required=True, metavar="SPEC",
                        help="bus to join: virtual:NAME, socketcan:vcan0, INTERFACE:CHANNEL")
    parser.add_argument("--realtime", action="store_true",
                        help="pace frames to the wall clock (default: accelerated, sim owns time)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated seconds to run (default: until Ctrl-C)")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="inject a fault: NAME@T[:DURATION][:DEVICE] (repeatable); names: "
                        "dropped_frames, stuck_sensor, noise_burst, torque_spike, silent_node, "
                        "late_frames, bus_off")
    parser.add_argument("--faults", default=None, metavar="PATH",
                        help="YAML file with a faults: list (as in config/sim.yaml)")
    parser.add_argument("--seed", type=int, default=0, help="noise seed (deterministic per seed)")
    parser.add_argument("--stack", type=int, default=None, metavar="N",
                        help="WOB disks on the BHA at start (default: initial_stack of sim.yaml)")
    parser.add_argument("--rig", default=None, metavar="PATH", help="rig config (config/rig.yaml)")
    parser.add_argument("--plant", default=None, metavar="PATH", help="plant config (config/sim.yaml)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def _open(bus_spec: str, realtime: bool) -> Any:
    from rig.bus import open_bus, parse_bus_spec
    from rig.errors import BusError

    if bus_spec.strip() == "sim":
        raise BusError("rig sim --bus 'sim': give a bus other nodes can join, "
                       "e.g. virtual:NAME or socketcan:vcan0")
    kwargs: dict[str, Any] = {}
    if parse_bus_spec(bus_spec).interface == "virtual" and not realtime:
        kwargs["preserve_timestamps"] = True  # accelerated: frames keep their simulated time
    return open_bus(bus_spec, **kwargs)


def run_sim(
    bus_spec: str,
    *,
    duration_s: float | None = None,
    realtime: bool = False,
    faults: Sequence[str] = (),
    faults_path: str | None = None,
    seed: int = 0,
    stack: int | None = None,
    rig_path: str | None = None,
    plant_path: str | None = None,
    stop_event: threading.Event | None = None,
    on_started: Callable[[Any], None] | None = None,
) -> dict[str, Any]:
    """Run the simulated rig on ``bus_spec`` until ``duration_s`` (or ``stop_event``).

    Returns the summary: mode, bus, simulated and wall seconds, frames sent and dropped,
    commands received, and in real time the lateness percentiles (ms).
    """
    from rig.config import load_rig_config
    from sim.rig import SimulatedRig, load_faults, load_plant_config, parse_fault_spec

    fault_list = [parse_fault_spec(spec) for spec in faults]
    if faults_path is not None:
        fault_list.extend(load_faults(faults_path))
    config = load_rig_config(rig_path)
    db = config.load_dbc()
    plant = load_plant_config(plant_path)
    stop = stop_event or threading.Event()
    bus = _open(bus_spec, realtime)
    try:
        with SimulatedRig(bus, db, config.raw, plant_config=plant, seed=seed,
                          faults=fault_list) as rig:
            if stack is not None:
                rig.set_disk_stack(stack)
            if on_started is not None:
                on_started(rig)
            wall0 = time.perf_counter()
            summary: dict[str, Any] = {"mode": "realtime" if realtime else "accelerated",
                                       "bus": bus_spec}
            if realtime:
                report = rig.run_realtime(duration_s=duration_s, stop_event=stop)
                summary.update(
                    p50_lateness_ms=report.p50_lateness_s * 1e3,
                    p99_lateness_ms=report.p99_lateness_s * 1e3,
                    max_lateness_ms=report.max_lateness_s * 1e3,
                )
            else:
                end = None if duration_s is None else rig.time_s + duration_s
                while not stop.is_set() and (end is None or rig.time_s < end - 1e-9):
                    step = CHUNK_S if end is None else min(CHUNK_S, end - rig.time_s)
                    rig.advance(step)
            summary.update(
                sim_s=rig.time_s,
                wall_s=time.perf_counter() - wall0,
                frames=rig.frames_sent,
                dropped=rig.frames_dropped,
                commands=rig.commands_received,
                stack=rig.disk_stack,
            )
            return summary
    finally:
        bus.shutdown()


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    def started(rig: Any) -> None:
        mode = "real time" if args.realtime else "accelerated"
        print(f"rig sim: running on {args.bus} ({mode}, stack {rig.disk_stack}); Ctrl-C stops",
              file=sys.stderr, flush=True)

    try:
        summary = run_sim(
            args.bus, duration_s=args.duration, realtime=args.realtime, faults=args.fault,
            faults_path=args.faults, seed=args.seed, stack=args.stack, rig_path=args.rig, plant_path=args.plant,
            stop_event=stop, on_started=started,
        )
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if args.json:
        print(json.dumps(summary))
        return 0
    line = (f"rig sim: {summary['mode']} on {summary['bus']}: {summary['sim_s']:.3f} sim s in "
            f"{summary['wall_s']:.3f} wall s, {summary['frames']} frames sent, "
            f"{summary['dropped']} dropped, {summary['commands']} commands received")
    print(line, file=sys.stdout)
    if args.realtime:
        print(f"rig sim: frame lateness against schedule: p50 {summary['p50_lateness_ms']:.3f} ms, "
              f"p99 {summary['p99_lateness_ms']:.3f} ms, max {summary['max_lateness_ms']:.3f} ms")
    return 0
