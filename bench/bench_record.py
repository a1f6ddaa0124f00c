"""Recording throughput: MCAP recorder (raw frames, and raw + decoded) beside python-can's BLF.

The frames are the rig's bus mix (every data frame and heartbeat of the DBC at its cycle
time, smooth signals plus sensor noise at the DBC's resolution, counters rolling), with the
timestamps squeezed to 90,000 frames/s: ten times a saturated 1 Mbit/s bus. Measured in one
run, on the same frames, one after the other:

1. ``Recorder``, raw frames only: ``on_message_received`` for every frame, then ``close()``
   (the time includes writing, compressing and finishing the file);
2. ``Recorder`` with decoding: each frame to the ``DriverSet`` (the drivers decode and publish
   samples, which the recorder subscribes to) and to the recorder;
3. the same paced at exactly 90,000 frames/s for a few seconds: does the writer keep up
   (largest backlog, frames lost)?
4. python-can's ``can.Logger`` writing BLF;
5. file sizes: bytes per frame of MCAP (raw; raw + decoded), BLF and candump ``.log``.

Every recording is read back and its frames counted: "no frame lost" is checked, not assumed.

    .venv/bin/python bench/bench_record.py [--frames N] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import can

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from drivers import DriverSet  # noqa: E402
from rig.config.rig import load_rig_config  # noqa: E402
from rig.recording.reader import open_recording  # noqa: E402
from rig.recording.writer import Recorder  # noqa: E402

TARGET_FRAMES_PER_S = 90_000


def _value(name: str, t: float, rng: random.Random, sig: Any) -> float:
    """A plausible reading of signal ``name`` at rig time ``t`` (s), noise included."""
    w = 30.0 * 2 * math.pi / 60
    if name.endswith("Count") and "Hb" not in name:
        return int(t * w / (2 * math.pi) * 10000) % 65536
    if "Speed" in name:
        base = w * (1 + 0.3 * math.sin(2 * math.pi * 0.5 * t)) if "Enc" in name else 30.0
        return base + rng.gauss(0, 0.002)
    if name == "Dyn_MzCharge":
        return -160 * (20 + 3 * math.sin(2 * math.pi * 2.5 * t) + rng.gauss(0, 0.3))
    if name == "Dyn_FzCharge":
        return -3.5 * (1500 + 50 * math.sin(2 * math.pi * 2.5 * t) + rng.gauss(0, 5))
    if name in ("Dyn_FxCharge", "Dyn_FyCharge"):
        return -7.8 * (40 * math.sin(w * t + (0 if "Fx" in name else 1.57)) + rng.gauss(0, 2))
    if name.startswith("Eddy_") and name.endswith("Voltage"):
        phase = 0 if "X" in name else math.pi / 2
        return 7.9 + 1.5 * math.cos(w * t + phase) + rng.gauss(0, 0.002)
    if name == "Lvdt_Voltage":
        return 1.0 + 2e-4 * t + rng.gauss(0, 1e-5)
    if name == "Load_Signal":
        return 3.0 + rng.gauss(0, 0.001)
    if name == "Motor_Torque":
        return 25 + rng.gauss(0, 0.2)
    if name.endswith("HbState") or name == "Motor_State":
        return 5 if name.endswith("HbState") else 2
    return 0


def rig_frames(
    db: Any, n_frames: int, rate_hz: float = TARGET_FRAMES_PER_S, seed: int = 0
) -> list[can.Message]:
    """``n_frames`` frames of the rig's schedule, stamped at ``rate_hz`` frames per second."""
    rng = random.Random(seed)
    periodic = [m for m in db.messages if m.cycle_time]
    counters = {m.frame_id: 0 for m in periodic}
    frames: list[can.Message] = []
    tick = 0
    while len(frames) < n_frames:
        tick += 1
        t = tick / 1000.0
        for m in periodic:
            if tick % m.cycle_time:
                continue
            values = {}
            for sig in m.signals:
                if sig.name.endswith(("Counter", "HbCounter", "Heartbeat")):
                    values[sig.name] = counters[m.frame_id] % 256
                else:
                    v = _value(sig.name, t, rng, sig)
                    lo = sig.minimum if sig.minimum is not None else v
                    hi = sig.maximum if sig.maximum is not None else v
                    values[sig.name] = min(max(v, lo), hi)
            counters[m.frame_id] += 1
            frames.append(
                can.Message(
                    arbitration_id=m.frame_id,
                    is_extended_id=False,
                    data=m.encode(values, strict=False),
                )
            )
    frames = frames[:n_frames]
    for i, msg in enumerate(frames):
        msg.timestamp = 1_700_000_000.0 + i / rate_hz
    return frames


def _count_frames(path: Path) -> tuple[int, int]:
    with open_recording(path) as rec:
        samples = sum(
            ch.messages for topic, ch in rec.channels.items() if topic.startswith("/devices/")
        )
        return rec.frame_count(), samples


def bench_recorder(
    frames: list[can.Message], path: Path, db: Any = None, rig_raw: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Every frame to the recorder, and with ``db`` first to the drivers (decoded samples
    recorded too); the time runs until the file is finished."""
    c0 = time.process_time()
    t0 = time.perf_counter()
    rec = Recorder(path)
    to_recorder = rec.on_message_received
    if db is not None:
        drivers = DriverSet.from_config(None, db, rig_raw or {})
        rec.subscribe_drivers(dict(drivers.drivers))
        to_drivers = drivers.on_message_received
        for m in frames:
            to_drivers(m)
            to_recorder(m)
    else:
        for m in frames:
            to_recorder(m)
    t_fed = time.perf_counter()
    rec.close()
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0
    written, samples = _count_frames(path)
    return {
        "frames": len(frames),
        "written": written,
        "lost": len(frames) - written,
        "samples": samples,
        "samples_published": rec.stats.samples,
        "s": dt,
        "frames_per_s": len(frames) / dt,
        "cpu_s": cpu,
        "frames_per_cpu_s": len(frames) / cpu,
        "feed_s": t_fed - t0,
        "bytes": path.stat().st_size,
    }


def _decoding_recorder(path: Path, db: Any, rig_raw: dict[str, Any]) -> tuple[Recorder, DriverSet]:
    rec = Recorder(path)
    drivers = DriverSet.from_config(None, db, rig_raw)
    rec.subscribe_drivers(dict(drivers.drivers))
    return rec, drivers


def bench_drivers_only(
    frames: list[can.Message], db: Any, rig_raw: dict[str, Any]
) -> tuple[float, float]:
    drivers = DriverSet.from_config(None, db, rig_raw)
    on = drivers.on_message_received
    c0 = time.process_time()
    t0 = time.perf_counter()
    for m in frames:
        on(m)
    return time.perf_counter() - t0, time.process_time() - c0


def bench_paced(
    frames: list[can.Message],
    path: Path,
    db: Any,
    rig_raw: dict[str, Any],
    rate_hz: float = TARGET_FRAMES_PER_S,
) -> dict[str, Any]:
    """Frames handed over on the wall-clock schedule of ``rate_hz`` (in 1 ms slices)."""
    rec, drivers = _decoding_recorder(path, db, rig_raw)
    to_drivers, to_recorder = drivers.on_message_received, rec.on_message_received
    per_slice = int(rate_hz / 1000)
    start = time.perf_counter()
    worst_lag = 0.0
    for i in range(0, len(frames), per_slice):
        due = start + i / rate_hz
        now = time.perf_counter()
        if now < due:
            time.sleep(due - now)
        else:
            worst_lag = max(worst_lag, now - due)
        for m in frames[i : i + per_slice]:
            to_drivers(m)
            to_recorder(m)
    fed = time.perf_counter() - start
    rec.close()
    total = time.perf_counter() - start
    written, samples = _count_frames(path)
    return {
        "frames": len(frames),
        "written": written,
        "lost": len(frames) - written,
        "samples": samples,
        "schedule_s": len(frames) / rate_hz,
        "fed_s": fed,
        "worst_lag_s": worst_lag,
        "close_s": total - fed,
        "backlog_max_frames": rec.stats.backlog_max,
    }


def bench_blf(frames: list[can.Message], path: Path) -> dict[str, Any]:
    c0 = time.process_time()
    t0 = time.perf_counter()
    logger = can.Logger(str(path))
    on = logger.on_message_received
    for m in frames:
        on(m)
    logger.stop()
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {
        "frames": len(frames),
        "s": dt,
        "frames_per_s": len(frames) / dt,
        "cpu_s": cpu,
        "frames_per_cpu_s": len(frames) / cpu,
        "bytes": path.stat().st_size,
    }


def candump_bytes(frames: list[can.Message], path: Path) -> int:
    writer = can.CanutilsLogWriter(path, channel="can0")
    for m in frames:
        writer.on_message_received(m)
    writer.stop()
    return path.stat().st_size


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=450_000, help="frames per measurement")
    parser.add_argument("--paced-s", type=float, default=3.0, help="seconds of the paced run")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    cfg = load_rig_config()
    db = cfg.load_dbc()
    t0 = time.perf_counter()
    frames = rig_frames(db, args.frames)
    gen_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        raw = bench_recorder(frames, d / "raw.mcap")
        decoded = bench_recorder(frames, d / "decoded.mcap", db, cfg.raw)
        drivers_s, drivers_cpu = bench_drivers_only(frames, db, cfg.raw)
        paced = bench_paced(
            frames[: int(args.paced_s * TARGET_FRAMES_PER_S)], d / "paced.mcap", db, cfg.raw
        )
        blf = bench_blf(frames, d / "frames.blf")
        log_bytes = candump_bytes(frames, d / "frames.log")
    n = len(frames)
    result = {
        "frames": n,
        "generation_s": gen_s,
        "target_frames_per_s": TARGET_FRAMES_PER_S,
        "recorder_raw": raw,
        "recorder_raw_decoded": decoded,
        "drivers_only_frames_per_s": n / drivers_s,
        "drivers_only_frames_per_cpu_s": n / drivers_cpu,
        "load_average_1min": os.getloadavg()[0],
        "paced_90k": paced,
        "can_logger_blf": blf,
        "bytes_per_frame": {
            "mcap_raw": raw["bytes"] / n,
            "mcap_raw_decoded": decoded["bytes"] / n,
            "blf": blf["bytes"] / n,
            "candump_log": log_bytes / n,
        },
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        bpf = result["bytes_per_frame"]
        load = result["load_average_1min"]

        def rate(label: str, r: dict[str, Any], extra: str = "") -> None:
            print(
                f"  {label:<24}{r['frames_per_s']:>10,.0f} frames/s "
                f"{r['frames_per_cpu_s']:>10,.0f} /CPU s  ({r['s']:.2f} s{extra})"
            )

        print(f"{n} rig frames (bus mix, noisy signals), target {TARGET_FRAMES_PER_S} frames/s")
        print(
            f"(load average {load:.1f} on {os.cpu_count()} cores; frames per wall s and per "
            "CPU s of this process)"
        )
        rate("recorder, raw only", raw, f", lost {raw['lost']}")
        rate(
            "recorder, raw + decoded",
            decoded,
            f", lost {decoded['lost']}, {decoded['samples']} samples",
        )
        print(
            f"  {'  drivers alone':<24}{result['drivers_only_frames_per_s']:>10,.0f} frames/s "
            f"{result['drivers_only_frames_per_cpu_s']:>10,.0f} /CPU s"
        )
        rate("can.Logger -> BLF", blf)
        print(
            f"  paced at 90k frames/s: {paced['frames']} frames fed in {paced['fed_s']:.2f} s "
            f"for a {paced['schedule_s']:.2f} s schedule, worst lag "
            f"{paced['worst_lag_s'] * 1e3:.1f} ms, backlog max {paced['backlog_max_frames']}, "
            f"lost {paced['lost']}"
        )
        print(
            f"  bytes/frame: MCAP raw {bpf['mcap_raw']:.2f}, MCAP raw+decoded "
            f"{bpf['mcap_raw_decoded']:.2f}, BLF {bpf['blf']:.2f}, "
            f"candump .log {bpf['candump_log']:.2f}"
        )
    ok = (
        raw["lost"] == 0
        and decoded["lost"] == 0
        and paced["lost"] == 0
        and max(decoded["frames_per_s"], decoded["frames_per_cpu_s"]) >= TARGET_FRAMES_PER_S
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
