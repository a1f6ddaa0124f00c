"""State and fault names come from the DBC's VAL_ tables, in the drivers and in the simulated
rig alike; a DBC whose table disagrees with the simulator's integer codes is refused."""

from __future__ import annotations

import re
import uuid

import can
import cantools
import pytest

from drivers import MotorDriver, device_config
from drivers.errors import DriverError
from rig.config.sim import load_plant_config
from sim.errors import ConfigError
from sim.rig import SimulatedRig


def _dbc_with(db_path, old: str, new: str, tmp_path):
    text = db_path.read_text()
    assert old in text
    path = tmp_path / "edited.dbc"
    path.write_text(text.replace(old, new))
    return cantools.database.load_file(str(path), database_format="dbc", strict=True)


def test_the_motor_driver_names_states_and_faults_as_the_dbc_does(db, rig_raw):
    motor = MotorDriver(None, db, device_config(rig_raw, "motor"))
    signal = db.get_message_by_name("MOTOR_STATUS").get_signal_by_name("Motor_FaultCode")
    assert motor.fault_names == {int(k): str(v) for k, v in signal.choices.items()}
    assert motor.fault_name(5) == "INTERNAL"  # the code the old hand-written copy missed
    assert motor.state_name(motor.state_code("FAULT")) == "FAULT"
    assert motor.state_name(99) == "99"
    with pytest.raises(DriverError, match="no drive state 'JAMMED'"):
        motor.state_code("JAMMED")


def test_an_edited_value_table_changes_what_the_driver_says(rig_config, rig_raw, tmp_path):
    db = _dbc_with(rig_config.dbc_path, '4 "FAULT"', '4 "TRIPPED"', tmp_path)
    motor = MotorDriver(None, db, device_config(rig_raw, "motor"))
    assert motor.state_name(4) == "TRIPPED"
    assert motor.state_code("TRIPPED") == 4


def test_the_simulated_rig_takes_its_names_from_the_dbc(db, rig_raw):
    bus = can.Bus(interface="virtual", channel=f"vt-{uuid.uuid4().hex[:8]}", ignore_config=True,
                  preserve_timestamps=True)
    try:
        sim = SimulatedRig(bus, db, rig_raw, load_plant_config(), seed=0)
        assert sim.fault_names[5] == "INTERNAL"
        assert sim.plant_state().motor_state == "DISABLED"
        sim.close()
    finally:
        bus.shutdown()


def test_a_dbc_whose_states_disagree_with_the_simulator_is_refused(rig_config, rig_raw, tmp_path):
    db = _dbc_with(rig_config.dbc_path, '2 "RUNNING" 3 "QUICK_STOP"', '2 "QUICK_STOP" 3 "RUNNING"',
                   tmp_path)
    bus = can.Bus(interface="virtual", channel=f"vt-{uuid.uuid4().hex[:8]}", ignore_config=True)
    try:
        with pytest.raises(ConfigError, match=re.escape("Motor_State")):
            SimulatedRig(bus, db, rig_raw, load_plant_config(), seed=0)
    finally:
        bus.shutdown()
