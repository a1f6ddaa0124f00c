"""A minimal commanding host for the simulated-rig tests, and tests of the frames it sees.

``SimRigHost`` opens a private virtual channel with two buses (the sim's, preserving simulated
timestamps, and the host's), builds a :class:`sim.rig.SimulatedRig` on it, sends MOTOR_CMD
frames every 20 ms (encoded with *cantools*, not with our codec) and keeps every frame the
rig sends. Decoding uses cantools strictly, so the tests check the simulator's own codec
against an independent one.
"""

from __future__ import annotations

import math
import uuid
from collections import defaultdict
from collections.abc import Iterable
from typing import Any

import can
import numpy as np

from rig.config.sim import load_plant_config
from sim.rig import SimulatedRig

RPM = 2.0 * math.pi / 60.0
CHUNK_S = 0.005


class SimRigHost:
    """Drive a SimulatedRig the way rig.session.core does in accelerated mode, and keep its frames."""

    def __init__(self, db: Any, rig_raw: dict[str, Any], *, seed: int = 0,
                 faults: Iterable[Any] = (), plant: dict[str, Any] | None = None,
                 stack: int | None = None) -> None:
        self.db = db
        self.channel = f"simrig-test-{uuid.uuid4().hex[:10]}"
        self.sim_bus = can.Bus(interface="virtual", channel=self.channel, ignore_config=True,
                               preserve_timestamps=True)
        self.bus = can.Bus(interface="virtual", channel=self.channel, ignore_config=True,
                           preserve_timestamps=True)
        try:
            if plant is None:
                plant = load_plant_config()
            self.rig = SimulatedRig(self.sim_bus, db, rig_raw, plant_config=plant, seed=seed,
                                    faults=tuple(faults))
        except BaseException:
            self.close()
            raise
        if stack is not None:
            self.rig.set_disk_stack(stack)
        self.cmd = db.get_message_by_name("MOTOR_CMD")
        self.target_rpm = 0.0
        self.enable = 0
        self.quick_stop = 0
        self.fault_reset = 0
        self.accel_rpm_s = 120.0
        self.heartbeat = 0
        self.heartbeat_alive = True
        self.commanding = True
        self.frames: list[can.Message] = []
        self.keep = True
        self._k = 0

    def close(self) -> None:
        if getattr(self, "rig", None) is not None:
            self.rig.close()
        self.sim_bus.shutdown()
        self.bus.shutdown()

    def __enter__(self) -> SimRigHost:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set(self, rpm: float | None = None, **fields: float) -> None:
        if rpm is not None:
            self.target_rpm = rpm
        for name, value in fields.items():
            setattr(self, name, value)

    def _send_command(self) -> None:
        if self.heartbeat_alive:
            self.heartbeat = (self.heartbeat + 1) % 256
        data = self.cmd.encode({
            "MotorCmd_TargetSpeed": self.target_rpm, "MotorCmd_Enable": self.enable,
            "MotorCmd_QuickStop": self.quick_stop, "MotorCmd_FaultReset": self.fault_reset,
            "MotorCmd_Accel": self.accel_rpm_s, "MotorCmd_Heartbeat": self.heartbeat,
        }, strict=True)
        self.bus.send(can.Message(timestamp=self.rig.time_s, arbitration_id=self.cmd.frame_id,
                                  is_extended_id=False, data=data))

    def run(self, duration_s: float) -> None:
        """Advance ``duration_s`` in 5 ms chunks, commanding every 20 ms, keeping the frames."""
        n = round(duration_s / CHUNK_S)
        for _ in range(n):
            if self.commanding and self._k % 4 == 0:
                self._send_command()
            self._k += 1
            self.rig.advance(CHUNK_S)
            self._drain()

    def _drain(self) -> None:
        q = self.bus.queue  # type: ignore[attr-defined]
        if not self.keep:
            q.queue.clear()
            return
        while True:
            msg = self.bus.recv(0.0)
            if msg is None:
                return
            self.frames.append(msg)

    def drive(self, rpm: float, duration_s: float) -> None:
        self.set(rpm, enable=1)
        self.run(duration_s)

    def clear(self) -> None:
        self.frames.clear()

    def by_name(self, name: str, start_s: float = -math.inf, end_s: float = math.inf) -> list[can.Message]:
        frame_id = self.db.get_message_by_name(name).frame_id
        return [m for m in self.frames if m.arbitration_id == frame_id and start_s <= m.timestamp < end_s]

    def decoded(self, name: str, start_s: float = -math.inf, end_s: float = math.inf) -> dict[str, np.ndarray]:
        """Signal arrays of message ``name`` (strict cantools decode), plus ``t`` (timestamps)."""
        out: dict[str, list[float]] = defaultdict(list)
        for msg in self.by_name(name, start_s, end_s):
            values = self.db.decode_message(msg.arbitration_id, msg.data, decode_choices=False,
                                            scaling=True, allow_truncated=False)
            out["t"].append(msg.timestamp)
            for key, value in values.items():
                out[key].append(float(value))
        return {k: np.array(v) for k, v in out.items()}


def test_every_frame_decodes_strictly_and_ids_are_known(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, seed=3, stack=4) as host:
        host.drive(20.0, 1.0)
        assert host.frames
        known = {m.frame_id for m in db.messages}
        for msg in host.frames:
            assert msg.arbitration_id in known
            message = db.get_message_by_frame_id(msg.arbitration_id)
            assert msg.dlc == message.length and len(msg.data) == message.length
            db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)


def test_frame_rates_match_the_dbc_cycle_times(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw) as host:
        host.run(2.0)
        for message in db.messages:
            if message.name == "MOTOR_CMD":
                continue
            frames = host.by_name(message.name)
            expected = 2.0 / (message.cycle_time / 1000.0)
            assert len(frames) == expected, message.name
            stamps = np.array([m.timestamp for m in frames])
            assert np.allclose(np.diff(stamps), message.cycle_time / 1000.0, atol=1e-9)
        # the timestamps are the simulated sample times, in order
        stamps = [m.timestamp for m in host.frames]
        assert stamps == sorted(stamps) and stamps[-1] == 2.0
