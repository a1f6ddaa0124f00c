"""Shared fixtures: the CAN database, the rig config, a virtual-channel leak check, FakeRig.

``FakeRig`` is a test double of ``sim.rig.SimulatedRig`` (same constructor and methods) that
encodes its frames with *cantools* (not with our codec) from known physical values, so the
drivers can be checked against exact numbers. It is deliberately simple: first-order-free
motor ramp at the commanded acceleration, heartbeat watchdog, constant sensor readings.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import can
import can.interfaces.virtual as can_virtual
import pytest

from rig.config.rig import RigConfig, load_dbc, load_rig_config

ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = ROOT / "config"


@pytest.fixture(autouse=True)
def no_virtual_channel_left_open() -> Iterator[None]:
    """Fail a test that leaves a python-can virtual channel open (as python-can's tests do)."""
    before = set(can_virtual.channels)
    yield
    leaked = set(can_virtual.channels) - before
    if leaked:
        with can_virtual.channels_lock:
            for channel in leaked:  # clean up so one leak does not fail every later test
                can_virtual.channels.pop(channel, None)
        pytest.fail(f"virtual CAN channel(s) left open: {sorted(map(str, leaked))}")


@pytest.fixture(scope="session")
def rig_config() -> RigConfig:
    return load_rig_config(CONFIG_DIR / "rig.yaml")


@pytest.fixture(scope="session")
def rig_raw(rig_config: RigConfig) -> dict[str, Any]:
    return rig_config.raw


@pytest.fixture(scope="session")
def db(rig_config: RigConfig) -> Any:
    return load_dbc(rig_config.dbc_path)


# ----- FakeRig ------------------------------------------------------------------------------
RPM_TO_RAD_S = 2.0 * math.pi / 60.0


class FakeRig:
    """A stand-in simulated rig: every DBC frame at its cycle time, values known exactly.

    Physical values: Fz = WOB of the disk stack, Mz = ``tob_Nm``, Fx = 12 N, Fy = -7 N,
    encoders at the motor speed, LVDT at ``position_m``, eddy probes at (x_m, y_m), load cell
    at ``load_N``. Frames are stamped with simulated time (the bus should preserve them).
    """

    tob_Nm = 20.0
    fx_N, fy_N = 12.0, -7.0
    position_m = 0.050
    x_m, y_m = 2.0e-4, -1.0e-4
    load_N = 1000.0

    def __init__(self, bus: can.BusABC, db: Any, rig_config: dict[str, Any],
                 plant_config: dict[str, Any] | None = None, seed: int = 0,
                 faults: Sequence[Any] = ()) -> None:
        self.bus = bus
        self.db = db
        self.cfg = rig_config
        self.cal = rig_config["calibration"]
        self.limits = rig_config["limits"]
        self._tick_us = 0
        self.n_disks = 0
        self.speed_rpm = 0.0
        self.target_rpm = 0.0
        self.accel_rpm_per_s = 0.0
        self.enabled = False
        self.quick_stopped = False
        self.fault_code = 0
        self.last_heartbeat: int | None = None
        self.last_heartbeat_change_s = 0.0
        self.angle_rad = 0.0
        self.drop: set[str] = set()  # message names not sent (a silent node)
        self.commands_received = 0
        self._messages = [m for m in db.messages if m.cycle_time and "HOST" not in m.senders]
        self._counters = {m.name: 0 for m in self._messages}
        self._closed = False

    @property
    def time_s(self) -> float:
        return self._tick_us / 1e6

    def set_disk_stack(self, n_disks: int) -> None:
        self.n_disks = n_disks

    def wob_N(self) -> float:
        w = self.cfg["wob"]
        return w["bha_weight_N"] + sum(w["disks_N"][: self.n_disks])

    def close(self) -> None:
        self._closed = True

    def advance(self, dt_s: float) -> None:
        self._apply_commands()
        end_us = self._tick_us + round(dt_s * 1e6)
        while self._tick_us < end_us:  # 1 kHz plant tick
            self._tick_us += 1000
            self._step_motor(1e-3)
            for m in self._messages:
                if self._tick_us % (m.cycle_time * 1000) == 0 and m.name not in self.drop:
                    self._send(m)

    def _apply_commands(self) -> None:
        while (msg := self.bus.recv(timeout=0)) is not None:
            if msg.arbitration_id != 0x080 or msg.is_error_frame or len(msg.data) != 8:
                continue
            cmd = self.db.decode_message(0x080, msg.data, decode_choices=False)
            self.commands_received += 1
            self.target_rpm = cmd["MotorCmd_TargetSpeed"]
            self.accel_rpm_per_s = cmd["MotorCmd_Accel"]
            self.enabled = bool(cmd["MotorCmd_Enable"])
            self.quick_stopped = bool(cmd["MotorCmd_QuickStop"])
            if cmd["MotorCmd_Heartbeat"] != self.last_heartbeat:
                self.last_heartbeat = cmd["MotorCmd_Heartbeat"]
                self.last_heartbeat_change_s = self.time_s
                if self.fault_code == 1:
                    self.fault_code = 0

    def _step_motor(self, dt: float) -> None:
        if self.last_heartbeat is not None and \
                self.time_s - self.last_heartbeat_change_s > self.limits["heartbeat_timeout_s"]:
            self.fault_code = 1  # HEARTBEAT_LOST
        running = self.enabled and not self.quick_stopped and self.fault_code == 0
        target = self.target_rpm if running else 0.0
        accel = self.accel_rpm_per_s if running else self.limits["quick_stop_decel_rpm_per_s"]
        step = accel * dt
        self.speed_rpm += max(-step, min(step, target - self.speed_rpm))
        self.angle_rad += self.speed_rpm * RPM_TO_RAD_S * dt

    def state(self) -> int:
        if self.fault_code:
            return 4
        if self.quick_stopped:
            return 3
        return 2 if self.enabled else 0

    def values(self, name: str) -> dict[str, float]:
        """Signal values of message ``name`` now (counter and status included)."""
        cal = self.cal
        counter = self._counters.get(name, 0)
        omega = self.speed_rpm * RPM_TO_RAD_S
        cpr = cal["top_encoder"]["counts_per_rev"]
        count = int(self.angle_rad / (2 * math.pi) * cpr) % 65536
        dyn = cal["dynamometer"]
        lv, ed, lc = cal["lvdt"], cal["eddy_probes"], cal["load_cell"]
        table: dict[str, dict[str, float]] = {
            "MOTOR_STATUS": {"Motor_ActualSpeed": self.speed_rpm, "Motor_Torque": self.tob_Nm,
                             "Motor_State": self.state(), "Motor_Status": 0,
                             "Motor_FaultCode": self.fault_code, "Motor_Counter": counter},
            "DYN_FXY": {"Dyn_FxCharge": self.fx_N * dyn["fx_pC_per_N"],
                        "Dyn_FyCharge": self.fy_N * dyn["fy_pC_per_N"], "Dyn_FxySat": 0,
                        "Dyn_Fxy_Status": 0, "Dyn_Fxy_Counter": counter},
            "DYN_FZMZ": {"Dyn_FzCharge": self.wob_N() * dyn["fz_pC_per_N"],
                         "Dyn_MzCharge": self.tob_Nm * dyn["mz_pC_per_Nm"], "Dyn_FzMzSat": 0,
                         "Dyn_FzMz_Status": 0, "Dyn_FzMz_Counter": counter},
            "ENC_TOP": {"EncTop_Count": count, "EncTop_Speed": omega, "EncTop_Status": 0,
                        "EncTop_Counter": counter},
            "ENC_BOT": {"EncBot_Count": count, "EncBot_Speed": omega, "EncBot_Status": 0,
                        "EncBot_Counter": counter},
            "EDDY_XY": {"Eddy_XVoltage": (self.x_m - ed["x_offset_m"]) / ed["x_gain_m_per_V"],
                        "Eddy_YVoltage": (self.y_m - ed["y_offset_m"]) / ed["y_gain_m_per_V"],
                        "Eddy_Status": 0, "Eddy_Counter": counter},
            "LVDT": {"Lvdt_Voltage": (self.position_m - lv["offset_m"]) / lv["gain_m_per_V"],
                     "Lvdt_Status": 0, "Lvdt_Counter": counter},
            "LOADCELL": {"Load_Signal": (self.load_N - lc["offset_N"]) / lc["gain_N_per_mV"],
                         "Load_Status": 0, "Load_Counter": counter},
        }
        if name in table:
            return table[name]
        message = self.db.get_message_by_name(name)  # heartbeats
        state, hb = (s.name for s in message.signals)
        return {state: 5, hb: counter}

    def _send(self, message: Any) -> None:
        data = message.encode(self.values(message.name), scaling=True, strict=True)
        self._counters[message.name] = (self._counters[message.name] + 1) % 256
        self.bus.send(can.Message(arbitration_id=message.frame_id, is_extended_id=False,
                                  data=data, timestamp=self.time_s))
