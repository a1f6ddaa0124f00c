"""Receive + decode + health-track throughput of the drivers, beside python-can's BLF logger.

The frames are the rig's bus mix at nominal rates (every data frame and heartbeat of the DBC,
encoded with cantools, counters rolling, timestamps on schedule). Measured on one core, in
one run, on the same frames:

1. ``DriverSet``: decode + calibration + sample times + health, frames handed in directly;
2. the same through a python-can virtual bus (receive included; the frames are queued first
   so the sender's cost is not counted): (a) the accelerated session's batched drain,
   (b) ``bus.recv()`` per frame, as ``can.Notifier`` does in real time;
3. ``can.Logger`` writing BLF (``BLFWriter.on_message_received`` + ``stop``).

    .venv/bin/python bench/bench_drivers.py [--frames N] [--json]

The target is >= 90,000 frames/s for (1) and (2a) (10 times a saturated 1 Mbit/s bus); (2b)
is reported beside (python-can's per-frame ``recv`` costs as much as our decoding).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import can

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from drivers import DriverSet  # noqa: E402
from rig.config.rig import load_rig_config  # noqa: E402

TARGET_FRAMES_PER_S = 90_000


def rig_frames(db: Any, n_frames: int) -> list[can.Message]:
    """``n_frames`` frames of the rig's nominal schedule, in time order."""
    periodic = [m for m in db.messages if m.cycle_time and "HOST" not in m.senders]
    templates = {}
    for m in periodic:
        values = {}
        for s in m.signals:
            values[s.name] = 0 if s.name.endswith(("Counter", "Status", "Sat", "State", "Code")) \
                else (s.minimum + s.maximum) / 4 if s.minimum is not None else 0
        templates[m.name] = values
    frames: list[can.Message] = []
    tick_us = 0
    counters = {m.name: 0 for m in periodic}
    while len(frames) < n_frames:
        tick_us += 1000
        for m in periodic:
            if tick_us % (m.cycle_time * 1000):
                continue
            values = dict(templates[m.name])
            counter_name = next(s.name for s in m.signals if s.name.endswith("Counter"))
            values[counter_name] = counters[m.name]
            counters[m.name] = (counters[m.name] + 1) % 256
            frames.append(can.Message(arbitration_id=m.frame_id, is_extended_id=False,
                                      data=m.encode(values), timestamp=tick_us / 1e6))
    return frames[:n_frames]


def bench_driverset(db: Any, raw: dict[str, Any], frames: list[can.Message]) -> tuple[float, DriverSet]:
    drivers = DriverSet.from_config(None, db, raw)
    on_message = drivers.on_message_received
    start = time.perf_counter()
    for msg in frames:
        on_message(msg)
    elapsed = time.perf_counter() - start
    assert drivers.accounted() == drivers.health.received == len(frames)
    assert sum(d.health.lost for d in drivers) == 0
    return len(frames) / elapsed, drivers


def bench_virtual_bus(db: Any, raw: dict[str, Any], frames: list[can.Message],
                      batched: bool = False) -> float:
    """Through a virtual bus: ``bus.recv()`` per frame (as ``can.Notifier`` does), or the
    accelerated session's batched drain (:meth:`rig.session.clock.AcceleratedClock.drain`)."""
    from rig.session.clock import AcceleratedClock

    channel = f"bench-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel, ignore_config=True,
                 preserve_timestamps=True, rx_queue_size=0) as tx, \
            can.Bus(interface="virtual", channel=channel, ignore_config=True) as rx:
        for msg in frames:
            tx.send(msg)
        drivers = DriverSet.from_config(rx, db, raw)
        on_message = drivers.on_message_received
        recv = rx.recv
        clock = AcceleratedClock(None, rx, [drivers])
        start = time.perf_counter()
        if batched:
            clock.drain()
        else:
            while (msg := recv(timeout=0)) is not None:
                on_message(msg)
        elapsed = time.perf_counter() - start
    assert drivers.health.received == len(frames)
    return len(frames) / elapsed


def bench_blf(frames: list[can.Message]) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.blf")
        logger = can.Logger(path)
        start = time.perf_counter()
        for msg in frames:
            logger.on_message_received(msg)
        logger.stop()
        elapsed = time.perf_counter() - start
        size = os.path.getsize(path)
    assert size > 0
    return len(frames) / elapsed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300_000)
    parser.add_argument("--repeat", type=int, default=3, help="best of N runs")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    config = load_rig_config()
    db = config.load_dbc()
    frames = rig_frames(db, args.frames)
    results: dict[str, Any] = {"frames": len(frames)}
    for name, fn in (("drivers_fps", lambda: bench_driverset(db, config.raw, frames)[0]),
                     ("virtual_bus_drain_plus_drivers_fps",
                      lambda: bench_virtual_bus(db, config.raw, frames, batched=True)),
                     ("virtual_bus_recv_plus_drivers_fps",
                      lambda: bench_virtual_bus(db, config.raw, frames)),
                     ("can_logger_blf_fps", lambda: bench_blf(frames))):
        results[name] = round(max(fn() for _ in range(args.repeat)))
    ok = min(results["drivers_fps"], results["virtual_bus_drain_plus_drivers_fps"]) \
        >= TARGET_FRAMES_PER_S
    results["target_fps"] = TARGET_FRAMES_PER_S
    results["ok"] = ok
    if args.json:
        print(json.dumps(results))
    else:
        print(f"frames: {len(frames)} (the rig's bus mix), best of {args.repeat}, one core")
        print(f"  DriverSet decode+health:           {results['drivers_fps']:>10,} frames/s")
        print(f"  virtual bus drain + DriverSet:     "
              f"{results['virtual_bus_drain_plus_drivers_fps']:>10,} frames/s")
        print(f"  virtual bus recv() + DriverSet:    "
              f"{results['virtual_bus_recv_plus_drivers_fps']:>10,} frames/s")
        print(f"  can.Logger BLF (python-can):       {results['can_logger_blf_fps']:>10,} frames/s")
        print(f"  target >= {TARGET_FRAMES_PER_S:,} frames/s: {'ok' if ok else 'NOT MET'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
