"""The motor as the run engine sees it: ``MotorControl`` and its adapter over the motor
driver (state names from the DBC's VAL_ table)."""

from __future__ import annotations

from typing import Any, Protocol

#: Motor considered stopped below this speed.
STOPPED_RPM = 0.2
#: Once stopped, the motor counts as turning again above this speed (the speed reading is
#: noisy around zero: about +-0.2 rpm).
TURNING_RPM = 0.5


class MotorControl(Protocol):
    """What the engine needs of the motor (``DriverMotorControl`` adapts the driver)."""

    def set_speed(self, rpm: float, accel_rpm_per_s: float) -> None: ...

    def quick_stop(self) -> None: ...

    def clear_quick_stop(self) -> None: ...

    def disable(self) -> None: ...

    def speed_rpm(self) -> float | None: ...

    def fault_code(self) -> int: ...


def motor_fault_states(db: Any) -> frozenset[int]:
    """Values of ``MOTOR_STATUS.Motor_State`` the DBC's VAL_ table names FAULT."""
    if db is None:
        return frozenset()
    choices = db.get_message_by_name("MOTOR_STATUS").get_signal_by_name("Motor_State").choices
    return frozenset(int(v) for v, name in (choices or {}).items() if str(name) == "FAULT")


class DriverMotorControl:
    """``MotorControl`` over ``drivers.motor.MotorDriver`` (limits are the driver's too)."""

    def __init__(self, driver: Any, db: Any = None) -> None:
        self.driver = driver
        self.fault_states = motor_fault_states(db if db is not None else getattr(driver, "db",
                                                                                  None))

    def set_speed(self, rpm: float, accel_rpm_per_s: float) -> None:
        d = self.driver
        d.set_acceleration_rpm_per_s(accel_rpm_per_s)
        if rpm > 0 and not d.command.enable and not d.command.quick_stop:
            d.enable()
        if rpm > 0:
            d.set_speed_rpm(rpm)
        else:
            d.stop_rotation()

    def quick_stop(self) -> None:
        self.driver.quick_stop()

    def clear_quick_stop(self) -> None:
        if self.driver.command.quick_stop:
            self.driver.enable()  # releases the quick stop; the target stays 0

    def disable(self) -> None:
        self.driver.disable()

    def speed_rpm(self) -> float | None:
        latest = self.driver.latest
        return None if latest is None else latest.speed_rpm

    def fault_code(self) -> int:
        latest = self.driver.latest
        if latest is None:
            return 0
        in_fault = int(latest.state) in self.fault_states
        return int(latest.fault_code) or (255 if in_fault else 0)
