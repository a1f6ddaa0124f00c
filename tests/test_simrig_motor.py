"""The simulated motor drive: speed ramp, states, quick stop and the heartbeat watchdog."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from tests.test_simrig_host import RPM, SimRigHost


def _state(host: SimRigHost) -> tuple[str, str]:
    s = host.rig.plant_state()
    return s.motor_state, s.fault_code


def test_watchdog_trips_200_ms_after_the_heartbeat_stops_changing(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, stack=2) as host:
        host.drive(20.0, 1.0)
        assert _state(host) == ("RUNNING", "NONE")
        # the command frames keep coming, but their heartbeat counter is frozen
        last_change = host.rig.time_s - 0.02  # the last command that changed it
        host.heartbeat_alive = False
        trip_time = None
        for _ in range(60):
            host.run(0.005)
            if _state(host)[0] == "FAULT" and trip_time is None:
                trip_time = host.rig.time_s
        assert trip_time is not None
        assert 0.2 < trip_time - last_change <= 0.21
        assert _state(host) == ("FAULT", "HEARTBEAT_LOST")
        # quick stop at the drive's quick-stop ramp, then held at zero
        assert host.rig.plant_state().motor_speed_rad_s == pytest.approx(0.0, abs=1e-3)
        status = host.decoded("MOTOR_STATUS", trip_time + 0.02)
        assert set(status["Motor_State"]) == {4.0} and set(status["Motor_FaultCode"]) == {1.0}
        assert set(status["Motor_Status"]) == {1.0}  # WARNING while faulted
        # commanding again does not restart it: the fault is latched until a reset edge
        host.heartbeat_alive = True
        host.run(0.3)
        assert _state(host) == ("FAULT", "HEARTBEAT_LOST")
        host.set(fault_reset=1)
        host.run(0.05)
        host.set(fault_reset=0)
        host.run(1.0)
        assert _state(host) == ("RUNNING", "NONE")
        assert host.rig.plant_state().motor_speed_rad_s == pytest.approx(20.0 * RPM, rel=5e-3)


def test_a_fault_reset_restarts_the_watchdog(db: Any, rig_raw: dict[str, Any]) -> None:
    """A host that reconnects after a heartbeat loss: its first frame (the reset edge) repeats
    the heartbeat value the drive saw last. The reset restarts the watchdog, so the fault
    clears and stays clear once the counter moves again (it used to re-trip at once)."""
    with SimRigHost(db, rig_raw) as host:
        host.drive(10.0, 0.5)
        host.commanding = False
        host.run(0.3)
        assert _state(host) == ("FAULT", "HEARTBEAT_LOST")
        host.set(0.0, enable=0, fault_reset=1)
        host.heartbeat_alive = False  # the reset frame carries the old counter
        host.commanding = True
        host.run(0.02)  # one command frame
        host.heartbeat_alive = True
        host.set(fault_reset=0)
        host.run(0.5)
        assert _state(host) == ("DISABLED", "NONE")
        # and a reset whose heartbeat then stays frozen trips again after the watchdog time
        host.heartbeat_alive = False
        host.run(0.25)
        assert _state(host) == ("FAULT", "HEARTBEAT_LOST")


def test_watchdog_trips_when_commands_stop_altogether(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw) as host:
        host.drive(10.0, 0.5)
        host.commanding = False
        host.run(0.18)
        assert _state(host)[0] == "RUNNING"
        host.run(0.05)
        assert _state(host) == ("FAULT", "HEARTBEAT_LOST")


def test_no_watchdog_before_the_first_command(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw) as host:
        host.commanding = False
        host.run(1.0)
        assert _state(host) == ("DISABLED", "NONE")


def test_quick_stop_decelerates_at_the_quick_stop_ramp_and_holds(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, stack=1) as host:
        host.set(accel_rpm_s=500.0)
        host.drive(300.0, 2.0)
        host.set(quick_stop=1)
        t0 = host.rig.time_s
        host.run(0.1)
        speeds = host.decoded("MOTOR_STATUS", t0 + 0.04, t0 + 0.12)  # 300 rpm in 0.15 s
        slope = np.polyfit(speeds["t"], speeds["Motor_ActualSpeed"], 1)[0]
        assert slope == pytest.approx(-2000.0, rel=0.05)  # sim.yaml motor.quick_stop_decel
        host.run(0.5)
        assert _state(host)[0] == "QUICK_STOP"
        assert host.rig.plant_state().motor_speed_rad_s == pytest.approx(0.0, abs=1e-3)
        host.set(quick_stop=0)
        host.run(2.0)
        assert _state(host)[0] == "RUNNING"


def test_disable_brakes_to_standstill_then_cuts_the_torque(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, stack=0) as host:
        host.set(accel_rpm_s=1000.0)
        host.drive(400.0, 1.0)
        host.set(enable=0)
        host.run(0.1)
        state = host.rig.plant_state()
        assert state.motor_state == "DISABLED"
        assert state.motor_speed_rad_s / RPM == pytest.approx(400.0 - 2000.0 * 0.1, abs=15.0)
        host.run(0.3)
        state = host.rig.plant_state()
        assert state.motor_torque_Nm == 0.0 and state.motor_speed_rad_s == 0.0
        host.run(0.5)
        assert host.rig.plant_state().motor_speed_rad_s == 0.0


@pytest.mark.parametrize("accel, expected", [(60.0, 60.0), (0.0, 2000.0), (5000.0, 2000.0)])
def test_acceleration_limit_from_the_command_capped_by_the_drive(
    db: Any, rig_raw: dict[str, Any], accel: float, expected: float,
) -> None:
    with SimRigHost(db, rig_raw) as host:
        host.set(accel_rpm_s=accel)
        host.set(200.0, enable=1)
        host.run(0.005)
        ramp = []
        for _ in range(40):
            host.run(0.005)
            ramp.append((host.rig.time_s, host.rig.plant_state().motor_speed_rad_s / RPM))
        t, w = np.array(ramp).T
        rising = (w > 5.0) & (w < 150.0)
        slope = np.polyfit(t[rising], w[rising], 1)[0] if rising.sum() > 2 else (w[-1] / (t[-1] - t[0]))
        assert slope == pytest.approx(expected, rel=0.08)


def test_target_speed_is_clamped_to_the_drive_maximum(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw) as host:
        host.set(accel_rpm_s=2000.0)
        host.drive(1500.0, 1.5)
        assert host.rig.plant_state().motor_speed_rad_s / RPM == pytest.approx(1370.0, rel=2e-3)
