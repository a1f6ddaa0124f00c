"""The simulated rig's frame stream in one scripted scenario, as exact bytes.

A few simulated seconds of :class:`sim.rig.SimulatedRig` driven like the accelerated session
drives it (``advance`` in 5 ms chunks, MOTOR_CMD every 20 ms on the bus, a column sink
optional), with motor commands (enable, speed changes, a quick stop, a lost heartbeat and the
watchdog's fault, a fault reset), a disk-stack change and every kind of injected fault. Each
frame becomes one 24-byte record (timestamp float64, arbitration id uint32, dlc uint32, the
payload zero-padded to 8 bytes) in the order a session's listeners get them (per ``advance``:
the column batches, then the frames that came over the bus).

Uses only the rig's public API, so the same scenario runs against any checkout: as a script,
``python tests/simrig_stream.py [ROOT]`` prints the SHA-256 of the stream produced by the
``sim`` and ``rig`` packages of ``ROOT`` (default: this checkout). That is how the digest pinned
in ``tests/test_simrig_stream.py`` was produced from the commit it names, and how that test's
oracle check recomputes it from that commit.
"""

from __future__ import annotations

import hashlib
import struct
import sys
import uuid
from pathlib import Path
from typing import Any

import numpy as np

SEED = 11
CHUNK_S = 0.005
DURATION_S = 4.0
FAULTS = (
    "dropped_frames@0.3:0.4:top_encoder",
    "silent_node@0.9:0.2:lvdt",
    "torque_spike@1.2",
    "stuck_sensor@1.4:0.3:bottom_encoder",
    "noise_burst@2.0:0.3:eddy_probes",
    "late_frames@2.2:0.2:load_cell",
    "bus_off@3.3:0.2:motor",
)
_RECORD = struct.Struct("<dII8s")


def _commands_at(t: float) -> dict[str, float] | None:
    """The MOTOR_CMD fields at ``t`` (None: the heartbeat is lost, nothing is sent)."""
    cmd = {"target": 0.0, "enable": 1, "quick_stop": 0, "fault_reset": 0, "accel": 120.0}
    if t < 0.05:
        cmd["enable"] = 0
    elif t < 1.0:
        cmd["target"] = 30.0
    elif t < 1.6:
        cmd["target"] = 54.0
    elif t < 1.8:
        cmd["quick_stop"] = 1
    elif t < 2.4:
        cmd["target"], cmd["accel"] = 20.0, 60.0
    elif t < 2.7:
        return None  # the host stops talking: the drive's watchdog trips (HEARTBEAT_LOST)
    elif t < 2.8:
        cmd["enable"], cmd["fault_reset"] = 0, 1
    else:
        cmd["target"] = 40.0
    return cmd


def records(root: Path | None = None, *, columns: bool = True, chunk_s: float = CHUNK_S,
            duration_s: float = DURATION_S, faults: tuple[str, ...] = FAULTS) -> list[bytes]:
    """The scenario's frames as records, one ``list`` item per ``advance`` call (its frames
    concatenated). ``root``: the checkout whose ``sim`` and ``rig`` run it (None: the
    imported ones). ``columns``: hand frames to a column sink (the session's path) or send
    every frame on the bus."""
    if root is not None:
        sys.path.insert(0, str(root))
    import can

    from rig.config.rig import load_rig_config
    from rig.config.sim import load_plant_config
    from sim.rig import SimulatedRig

    base = Path(root) if root is not None else Path(__file__).resolve().parents[1]
    config = load_rig_config(base / "config" / "rig.yaml")
    db = config.load_dbc()
    msg = db.get_message_by_name("MOTOR_CMD")
    channel = f"simrig-stream-{uuid.uuid4().hex[:10]}"
    sim_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True,
                      preserve_timestamps=True)
    host = can.Bus(interface="virtual", channel=channel, ignore_config=True,
                   preserve_timestamps=True)
    out: list[bytes] = []
    try:
        rig = SimulatedRig(sim_bus, db, config.raw, load_plant_config(), seed=SEED, faults=faults)
        rig.set_disk_stack(2)
        parts: list[tuple[Any, ...]] = []
        if columns:
            rig.column_sink = parts.append
        heartbeat = 0
        n_chunks = round(duration_s / chunk_s)
        per_command = max(1, round(0.02 / chunk_s))
        for k in range(n_chunks):
            t = rig.time_s
            if k % per_command == 0 and (cmd := _commands_at(t)) is not None:
                heartbeat = (heartbeat + 1) % 256
                data = msg.encode({
                    "MotorCmd_TargetSpeed": cmd["target"], "MotorCmd_Enable": cmd["enable"],
                    "MotorCmd_QuickStop": cmd["quick_stop"],
                    "MotorCmd_FaultReset": cmd["fault_reset"],
                    "MotorCmd_Accel": cmd["accel"], "MotorCmd_Heartbeat": heartbeat,
                }, strict=True)
                host.send(can.Message(timestamp=t, arbitration_id=msg.frame_id,
                                      is_extended_id=False, data=data))
            if abs(t - 3.0) < 1e-9:
                rig.set_disk_stack(5)
            rig.advance(chunk_s)
            chunk = []
            for ts, ids, dlcs, payload in parts:
                for i in range(len(ts)):
                    n = int(dlcs[i])
                    chunk.append(_RECORD.pack(float(ts[i]), int(ids[i]), n,
                                              bytes(np.asarray(payload[i, :n], dtype=np.uint8))))
            parts.clear()
            while (frame := host.recv(0)) is not None:
                chunk.append(_RECORD.pack(float(frame.timestamp), frame.arbitration_id,
                                          frame.dlc, bytes(frame.data[:frame.dlc])))
            out.append(b"".join(chunk))
        counts = (rig.frames_sent, rig.frames_dropped, rig.commands_received)
        out.append(struct.pack("<3q", *counts))
        rig.close()
    finally:
        sim_bus.shutdown()
        host.shutdown()
    return out


def digest(chunks: list[bytes]) -> str:
    h = hashlib.sha256()
    for chunk in chunks:
        h.update(chunk)
    return h.hexdigest()


if __name__ == "__main__":
    where = Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else None
    stream = records(where)
    print(digest(stream), sum(len(c) for c in stream[:-1]) // _RECORD.size)
