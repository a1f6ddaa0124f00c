"""Benchmark of the simulated rig: accelerated speed ratio and real-time lateness.

Every device at its nominal DBC rate (~3,870 frames/s). Accelerated mode is measured as the
session runs it: ``advance`` in chunks of 5 ms of simulated time on a python-can virtual bus
with one receiving bus (the host side) on the same channel, the motor commanded at 30 rpm with
2 disks. The receiving bus is drained between chunks: that cost is the host's, so it is timed
apart and reported beside the simulator's own figure. Real-time mode runs
``run_realtime`` for a few seconds and reports the lateness of frames against their schedule.

    .venv/bin/python bench/bench_simrig.py [--sim-seconds 20] [--realtime-seconds 3] [--chunk-ms 5]
        [--columns] [--json]

``--columns`` measures the accelerated session's own path: the frames handed over as arrays
(``SimulatedRig.column_sink``) instead of sent on the bus as ``can.Message`` objects.

The machine may be shared: besides wall time the accelerated figure is also given per CPU
second of the simulating thread (``time.thread_time``), which is what an idle machine shows.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import can
import cantools

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's packages (as bench_tob.py), not an installed copy


def _open(channel: str, preserve: bool) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, preserve_timestamps=preserve,
                   ignore_config=True)


def _command(db: Any, t: float, rpm: float, heartbeat: int) -> can.Message:
    cmd = db.get_message_by_name("MOTOR_CMD")
    data = cmd.encode({"MotorCmd_TargetSpeed": rpm, "MotorCmd_Enable": 1, "MotorCmd_QuickStop": 0,
                       "MotorCmd_FaultReset": 0, "MotorCmd_Accel": 120.0,
                       "MotorCmd_Heartbeat": heartbeat})
    return can.Message(timestamp=t, arbitration_id=cmd.frame_id, is_extended_id=False, data=data)


def bench_accelerated(sim_seconds: float, chunk_s: float = 0.005,
                      columns: bool = False) -> dict[str, float]:
    from rig.config.rig import load_rig_config
    from rig.config.sim import load_plant_config
    from sim.rig import SimulatedRig

    db = cantools.database.load_file(ROOT / "config" / "aberdeen.dbc", database_format="dbc",
                                     strict=True)
    rig_config = load_rig_config(ROOT / "config" / "rig.yaml").raw
    sim_bus = _open("bench-simrig", True)
    host_bus = _open("bench-simrig", True)
    try:
        rig = SimulatedRig(sim_bus, db, rig_config, load_plant_config(), seed=1)
        rig.set_disk_stack(2)
        handed: list[Any] = []
        if columns:  # the session's path: the frames handed over as arrays, not on the bus
            rig.column_sink = handed.append
        rig.advance(0.05)  # compile / load the kernel cache outside the timing
        while host_bus.recv(0) is not None:
            pass
        n_chunks = round(sim_seconds / chunk_s)
        sim_wall = 0.0
        sim_cpu = 0.0
        drain_wall = 0.0
        frames = 0
        heartbeat = 0
        perf = time.perf_counter
        cpu = time.thread_time
        for k in range(n_chunks):
            if k % 4 == 0:  # the host's 20 ms command with its heartbeat
                heartbeat = (heartbeat + 1) % 256
                host_bus.send(_command(db, rig.time_s, 30.0, heartbeat))
            c0 = cpu()
            t0 = perf()
            frames += rig.advance(chunk_s)
            t1 = perf()
            sim_cpu += cpu() - c0
            q = host_bus.queue  # type: ignore[attr-defined]
            while not q.empty():
                q.get_nowait()
            handed.clear()
            drain_wall += perf() - t1
            sim_wall += t1 - t0
        sim_s = n_chunks * chunk_s
        return {
            "sim_seconds": sim_s,
            "frames": frames,
            "frames_per_sim_s": frames / sim_s,
            "wall_s": sim_wall,
            "speed_ratio": sim_s / sim_wall,
            "cpu_s": sim_cpu,
            "speed_ratio_cpu": sim_s / sim_cpu,
            "frames_per_wall_s": frames / sim_wall,
            "host_drain_wall_s": drain_wall,
            "speed_ratio_with_drain": sim_s / (sim_wall + drain_wall),
        }
    finally:
        sim_bus.shutdown()
        host_bus.shutdown()


def bench_realtime(seconds: float) -> dict[str, float]:
    from rig.config.rig import load_rig_config
    from rig.config.sim import load_plant_config
    from sim.rig import SimulatedRig

    db = cantools.database.load_file(ROOT / "config" / "aberdeen.dbc", database_format="dbc",
                                     strict=True)
    rig_config = load_rig_config(ROOT / "config" / "rig.yaml").raw
    sim_bus = _open("bench-simrig-rt", False)
    host_bus = _open("bench-simrig-rt", False)
    try:
        rig = SimulatedRig(sim_bus, db, rig_config, load_plant_config(), seed=1)
        rig.advance(0.01)
        report = rig.run_realtime(duration_s=seconds)
        received = 0
        while host_bus.recv(0) is not None:
            received += 1
        return {
            "sim_seconds": report.sim_duration_s,
            "wall_s": report.wall_s,
            "frames": report.frames,
            "received": received,
            "p50_lateness_ms": report.p50_lateness_s * 1e3,
            "p99_lateness_ms": report.p99_lateness_s * 1e3,
            "max_lateness_ms": report.max_lateness_s * 1e3,
        }
    finally:
        sim_bus.shutdown()
        host_bus.shutdown()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-seconds", type=float, default=20.0)
    parser.add_argument("--realtime-seconds", type=float, default=3.0)
    parser.add_argument("--columns", action="store_true",
                        help="hand the frames over as arrays (the in-process session's path)")
    parser.add_argument("--chunk-ms", type=float, default=5.0,
                        help="simulated time per advance() call (rig.session.core uses 5 ms)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = {
        "accelerated": bench_accelerated(args.sim_seconds, args.chunk_ms / 1000.0,
                                         args.columns),
        "realtime": bench_realtime(args.realtime_seconds),
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    acc, rt = result["accelerated"], result["realtime"]
    path = "column hand-over" if args.columns else "on the bus"
    print(f"simulated rig, accelerated ({args.chunk_ms:g} ms chunks, {path}): "
          f"{acc['sim_seconds']:.1f} sim s "
          f"in {acc['wall_s']:.3f} wall s "
          f"= {acc['speed_ratio']:.1f}x real time ({acc['speed_ratio_cpu']:.1f}x per CPU second of "
          f"the simulating thread), {acc['frames_per_wall_s']:,.0f} frames/s "
          f"({acc['frames_per_sim_s']:,.0f} frames per sim s); with the host-side queue drain "
          f"{acc['speed_ratio_with_drain']:.1f}x")
    print(f"simulated rig, real time: {rt['frames']} frames in {rt['wall_s']:.2f} s, lateness "
          f"p50 {rt['p50_lateness_ms']:.3f} ms, p99 {rt['p99_lateness_ms']:.3f} ms, "
          f"max {rt['max_lateness_ms']:.3f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
