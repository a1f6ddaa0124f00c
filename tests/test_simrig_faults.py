"""Fault injection: each fault does what its name says, from specs and from YAML."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import yaml

from rig.config.sim import load_faults, load_plant_config
from rig.errors import ConfigError as RigConfigError
from sim.errors import ConfigError
from sim.rig import Fault, faults_from_config, parse_fault_spec
from tests.test_simrig_host import SimRigHost


def _mz(host: SimRigHost, rig_raw: dict[str, Any], start: float, end: float) -> tuple[np.ndarray, np.ndarray]:
    d = host.decoded("DYN_FZMZ", start, end)
    return d["t"], d["Dyn_MzCharge"] / rig_raw["calibration"]["dynamometer"]["mz_pC_per_Nm"]


def test_spec_parsing() -> None:
    f = parse_fault_spec("silent_node@3:2:lvdt")
    assert (f.name, f.at_s, f.duration_s, f.device) == ("silent_node", 3.0, 2.0, "lvdt")
    f = parse_fault_spec("stuck_sensor@5:bottom_encoder")
    assert (f.at_s, f.duration_s, f.device) == (5.0, 1.0, "bottom_encoder")
    f = parse_fault_spec("torque_spike@12.5")
    assert (f.duration_s, f.device) == (0.05, "dynamometer")
    assert parse_fault_spec("bus_off@1").device is None  # every node


@pytest.mark.parametrize("spec, key, expected", [
    ("bogus@1", "fault.name", "one of dropped_frames"),
    ("silent_node", "fault spec", "NAME@T[:DURATION][:DEVICE]"),
    ("silent_node@x", "fault spec: T", "a time in s"),
    ("silent_node@1:-2", "fault.duration_s", "a number > 0"),
    ("silent_node@1:2:teapot", "fault.device", "one of motor"),
    ("torque_spike@1:0.1:lvdt", "fault.device", "dynamometer"),
    ("silent_node@1:2:lvdt:extra", "fault spec", "NAME@T"),
])
def test_bad_specs_name_the_spec_expected_and_found(spec: str, key: str, expected: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_fault_spec(spec)
    assert err.value.key == key
    assert expected in err.value.expected
    assert spec in str(err.value)


def test_faults_from_yaml() -> None:
    entries = yaml.safe_load("""
- {name: noise_burst, at_s: 2.0, duration_s: 0.5, device: eddy_probes, factor: 5}
- {name: late_frames, at_s: 1.0, device: lvdt, delay_s: 0.03}
- dropped_frames@4:1:top_encoder
""")
    faults = faults_from_config(entries, "f.yaml")
    assert faults[0] == Fault("noise_burst", 2.0, 0.5, "eddy_probes", {"factor": 5.0})
    assert faults[1].params == {"delay_s": 0.03} and faults[1].duration_s == 1.0
    assert faults[2].device == "top_encoder" and faults[2].params == {"fraction": 0.5}
    with pytest.raises(ConfigError, match=r"f.yaml: faults\[0\].colour: expected a parameter"):
        faults_from_config([{"name": "stuck_sensor", "at_s": 1, "colour": 2}], "f.yaml")
    with pytest.raises(ConfigError, match=r"faults\[0\].at_s: expected a value"):
        faults_from_config([{"name": "stuck_sensor"}], "f.yaml")


def test_faults_listed_in_the_plant_config_are_applied(db: Any, rig_raw: dict[str, Any]) -> None:
    plant = load_plant_config()
    plant["faults"] = [{"name": "silent_node", "at_s": 0.5, "duration_s": 0.3, "device": "lvdt"}]
    with SimRigHost(db, rig_raw, plant=plant) as host:
        host.run(1.0)
        assert not host.by_name("LVDT", 0.5, 0.8) and not host.by_name("HB_LVDT", 0.5, 0.8)
        assert len(host.by_name("LVDT", 0.8, 1.0)) == 20


def test_torque_spike_goes_over_the_tob_limit_for_its_duration(db: Any, rig_raw: dict[str, Any]) -> None:
    limit = rig_raw["limits"]["tob_Nm"]
    with SimRigHost(db, rig_raw, stack=4, faults=["torque_spike@2"]) as host:
        host.drive(20.0, 2.5)
        t, mz = _mz(host, rig_raw, 1.0, 2.5)
        over = t[mz > limit]
        assert over.size > 0
        assert over.min() >= 2.0 and over.max() < 2.05
        assert mz.max() > 1.2 * limit
        assert np.all(mz[t < 2.0] < 0.3 * limit) and np.all(mz[t > 2.06] < 0.3 * limit)


def test_dropped_frames_leave_counter_gaps(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, faults=["dropped_frames@1:1:top_encoder"]) as host:
        host.run(2.5)
        enc = host.decoded("ENC_TOP")
        inside = (enc["t"] >= 1.0) & (enc["t"] < 2.0)
        assert inside.sum() == pytest.approx(250, abs=40)  # half of 500 frames lost
        gaps = np.diff(enc["EncTop_Counter"]) % 256
        assert gaps.max() > 1 and gaps.sum() == 1249  # the counter ran on: 1250 samples in 2.5 s
        assert len(host.decoded("ENC_BOT")["t"]) == 1250  # other devices untouched
        hb = host.decoded("HB_ENC_TOP")["t"]
        hb_inside = ((hb >= 1.0) & (hb < 2.0)).sum()
        assert host.rig.frames_dropped == (500 - inside.sum()) + (10 - hb_inside)


def test_stuck_sensor_repeats_its_last_values_with_running_counter(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, faults=["stuck_sensor@1:0.5:bottom_encoder"]) as host:
        host.drive(30.0, 2.0)
        enc = host.decoded("ENC_BOT", 1.0, 1.5)
        assert len(set(enc["EncBot_Count"])) == 1 and len(set(enc["EncBot_Speed"])) == 1
        assert np.all(np.diff(enc["EncBot_Counter"]) % 256 == 1)
        assert set(enc["EncBot_Status"]) == {0.0}  # nothing tells the host: it must notice
        after = host.decoded("ENC_BOT", 1.5, 2.0)
        assert len(set(after["EncBot_Count"])) > 200


def test_noise_burst_multiplies_the_noise(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, faults=["noise_burst@1:1:dynamometer"]) as host:
        host.run(3.0)  # motor stopped: Fz is the dead weight plus noise
        cal = rig_raw["calibration"]["dynamometer"]["fz_pC_per_N"]
        quiet = host.decoded("DYN_FZMZ", 2.0, 3.0)["Dyn_FzCharge"] / cal
        burst = host.decoded("DYN_FZMZ", 1.0, 2.0)["Dyn_FzCharge"] / cal
        assert burst.std() / quiet.std() == pytest.approx(20.0, rel=0.15)


def test_silent_node_sends_nothing_and_its_counters_run_on(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, faults=["silent_node@1:0.5:eddy_probes"]) as host:
        host.run(2.0)
        assert not host.by_name("EDDY_XY", 1.0, 1.5) and not host.by_name("HB_EDDY", 1.0, 1.5)
        eddy = host.decoded("EDDY_XY")
        gaps = np.diff(eddy["Eddy_Counter"]) % 256
        assert sorted(set(gaps)) == [1, 251]  # 250 samples missing
        assert len(host.by_name("DYN_FXY", 1.0, 1.5)) == 500


def test_late_frames_arrive_late_and_after_the_others(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, faults=["late_frames@1:0.2:lvdt"]) as host:
        host.run(1.5)
        lvdt = host.decoded("LVDT")
        order = np.argsort(lvdt["Lvdt_Counter"], kind="stable")
        counters = lvdt["Lvdt_Counter"][order]
        assert np.array_equal(counters, np.arange(150))  # none lost (150 < 256: no wrap)
        stamps = lvdt["t"][order]
        late = (stamps > 1.0) & (stamps < 1.26)
        sample_times = (counters + 1) * 0.01  # counter 0 is the first sample, at 10 ms
        delays = stamps - sample_times
        assert np.allclose(delays[late & (sample_times >= 1.0) & (sample_times < 1.2)], 0.05)
        assert np.allclose(delays[sample_times >= 1.2], 0.0)
        # a late frame reaches the host after frames of other devices sampled later
        index = next(i for i, m in enumerate(host.frames) if m.arbitration_id == 0x130 and m.timestamp > 1.0)
        assert host.frames[index - 1].timestamp <= host.frames[index].timestamp


def test_bus_off_silences_every_node_then_they_restart(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, stack=2, faults=["bus_off@1:0.5"]) as host:
        host.drive(20.0, 2.0)
        assert not [m for m in host.frames if 1.0 <= m.timestamp < 1.5]
        state = host.rig.plant_state()
        assert (state.motor_state, state.fault_code) == ("FAULT", "BUS_OFF")
        assert abs(state.motor_speed_rad_s) < 1e-3
        status = host.decoded("MOTOR_STATUS", 1.5)
        assert status["Motor_Counter"][0] == 0  # the node restarted
        assert set(status["Motor_FaultCode"]) == {4.0}
        hb = host.decoded("HB_ENC_TOP", 1.5)
        assert hb["EncTop_HbState"][0] == 0 and hb["EncTop_HbCounter"][0] == 0  # boot-up first


def test_bus_off_of_one_node(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, faults=["bus_off@0.5:0.5:load_cell"]) as host:
        host.drive(10.0, 1.5)
        assert not host.by_name("LOADCELL", 0.5, 1.0)
        assert host.rig.plant_state().motor_state == "RUNNING"
        assert len(host.by_name("DYN_FZMZ", 0.5, 1.0)) == 500


def test_faults_from_a_separate_yaml_file(tmp_path: Any) -> None:
    path = tmp_path / "faults.yaml"
    path.write_text("faults:\n  - {name: torque_spike, at_s: 3, amplitude_Nm: 180}\n")
    (fault,) = load_faults(path)
    assert (fault.name, fault.at_s, fault.params["amplitude_Nm"]) == ("torque_spike", 3.0, 180.0)
    path.write_text("- bus_off@2\n")
    assert load_faults(path)[0].device is None
    path.write_text("other: 1\n")
    with pytest.raises(RigConfigError, match=r"faults.yaml:1: other: expected one of the keys faults"):
        load_faults(path)
    path.write_text("faults:\n  - {name: meteor, at_s: 3}\n")
    with pytest.raises(RigConfigError, match=r"faults.yaml:2: faults\[0\].name: expected one of"):
        load_faults(path)
