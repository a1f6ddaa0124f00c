#!/usr/bin/env python3
"""The simulated rig as a node on a SocketCAN bus, paced to the wall clock times a scale.

    tools/vcan/paced_sim.py [--bus socketcan:vcan0] [--time-scale S] [--seed N] [--fault SPEC]...

``--time-scale 1`` is real time (what ``rig sim --bus socketcan:vcan0 --realtime`` does);
``--time-scale 0.1`` runs the rig ten times slower than the wall clock, for the QEMU TCG guest
of ``tools/vcan_guest.py``, where Python is 15-30x slower than on the host and the full
3900 frames/s of the rig cannot be produced (nor decoded) in real time. The frames, their
counters and the plant are the same; only the pacing differs.

Control on stdin, one command a line (for tests): ``stack N`` (put N disks on the BHA),
``fault SPEC`` (inject a fault; ``NAME@+T...`` is T seconds from now), ``pause``, ``resume``, ``quit``. Prints
``paced_sim: ready`` when it starts sending and ``paced_sim: stack N`` etc. when done.
SIGINT / SIGTERM stop it cleanly.
"""

from __future__ import annotations

import argparse
import queue
import signal
import sys
import threading
import time
from collections.abc import Sequence

CHUNK_S = 0.005  # simulated time per advance(): 5 ms, like the accelerated clock


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="tools/vcan/paced_sim.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--bus", default="socketcan:vcan0", help="bus spec (socketcan:vcan0)")
    parser.add_argument("--time-scale", type=float, default=1.0,
                        help="simulated seconds per wall-clock second (1 = real time)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="fault NAME@T[:DURATION][:DEVICE] (sim time), repeatable")
    parser.add_argument("--duration", type=float, default=None, help="sim seconds, then stop")
    parser.add_argument("--max-lag", type=float, default=0.05,
                        help="wall seconds behind schedule before the clock slips (0.05)")
    args = parser.parse_args(argv)
    if not 0 < args.time_scale <= 1.0:
        parser.error(f"--time-scale: expected 0 < S <= 1, found {args.time_scale}")
    return args


def _read_commands(commands: queue.Queue[str]) -> None:
    for line in sys.stdin:
        commands.put(line.strip())
    commands.put("eof")


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    from rig.bus import open_bus
    from rig.config import load_rig_config
    from sim.rig import SimulatedRig

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    config = load_rig_config()
    db = config.load_dbc()
    bus = open_bus(args.bus)
    commands: queue.Queue[str] = queue.Queue()
    threading.Thread(target=_read_commands, args=(commands,), daemon=True).start()
    lateness_max_s = 0.0
    try:
        sim = SimulatedRig(bus, db, config.raw, seed=args.seed, faults=args.fault)
        sim.set_disk_stack(0)
        sim.advance(0.0)  # load or compile the kernel before the clock starts
        print(f"paced_sim: ready (time scale {args.time_scale:g}, seed {args.seed})", flush=True)
        wall0 = time.monotonic()
        sim0 = start_s = sim.time_s
        paused = False
        slipped_s, slips = 0.0, 0
        while not stop.is_set():
            while not commands.empty():
                command = commands.get_nowait()
                word, _, rest = command.partition(" ")
                if word == "stack":
                    sim.set_disk_stack(int(rest))
                    print(f"paced_sim: stack {int(rest)}", flush=True)
                elif word == "fault":  # NAME@+T...: T seconds from now
                    name, at, tail = rest.partition("@+")
                    if at:
                        offset, colon, more = tail.partition(":")
                        rest = f"{name}@{sim.time_s + float(offset):.6f}{colon}{more}"
                    sim.add_fault(rest)
                    print(f"paced_sim: fault {rest}", flush=True)
                elif word == "pause":
                    paused = True
                    print("paced_sim: paused", flush=True)
                elif word == "resume":
                    paused = False
                    wall0, sim0 = time.monotonic(), sim.time_s  # the clock starts again
                    print("paced_sim: resumed", flush=True)
                elif word == "quit":
                    stop.set()
            if paused:
                stop.wait(0.02)
                continue
            if args.duration is not None and sim.time_s - start_s >= args.duration:
                break
            sim.advance(CHUNK_S)
            due = wall0 + (sim.time_s - sim0) / args.time_scale
            wait = due - time.monotonic()
            if wait > 0:
                stop.wait(wait)
            else:
                lateness_max_s = max(lateness_max_s, -wait)
                if -wait > args.max_lag:
                    # starved (a busy guest): slip the clock instead of racing to catch up,
                    # which would run simulated time ahead of the host's commands
                    wall0 += -wait
                    slipped_s += -wait
                    slips += 1
        sim.close()
        print(f"paced_sim: stopped at sim time {sim.time_s:.3f} s, max lateness "
              f"{lateness_max_s * 1e3:.1f} ms, clock slipped {slips} times by "
              f"{slipped_s:.3f} s wall in all", flush=True)
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
