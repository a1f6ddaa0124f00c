"""The simulated rig's frames, decoded with cantools, against the physics they should carry."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest

from rig.config.sim import load_plant_config
from tests.test_simrig_host import RPM, SimRigHost


def _cal(rig_raw: dict[str, Any], device: str) -> dict[str, float]:
    return rig_raw["calibration"][device]


def _wob(rig_raw: dict[str, Any], n: int) -> float:
    return rig_raw["wob"]["bha_weight_N"] + sum(rig_raw["wob"]["disks_N"][:n])


def test_encoder_speeds_match_the_target_after_the_ramp(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, seed=1, stack=3) as host:
        host.set(accel_rpm_s=60.0)
        host.drive(30.0, 2.0)  # ramp 0.5 s at 60 rpm/s, then steady
        status = host.decoded("MOTOR_STATUS", 0.1, 0.4)
        slope = np.polyfit(status["t"], status["Motor_ActualSpeed"], 1)[0]
        assert slope == pytest.approx(60.0, rel=0.03)  # the commanded acceleration limit
        for name, prefix, device in (("ENC_TOP", "EncTop", "top_encoder"),
                                     ("ENC_BOT", "EncBot", "bottom_encoder")):
            enc = host.decoded(name, 1.0, 2.0)
            assert enc[f"{prefix}_Speed"].mean() == pytest.approx(30.0 * RPM, rel=2e-3)
            # the speed from the counts (unwrapped modulo 65536) agrees
            counts = np.unwrap(enc[f"{prefix}_Count"], period=65536)
            cpr = _cal(rig_raw, device)["counts_per_rev"]
            speed = (counts[-1] - counts[0]) / cpr * 2 * math.pi / (enc["t"][-1] - enc["t"][0])
            assert speed == pytest.approx(30.0 * RPM, rel=2e-3)
        status = host.decoded("MOTOR_STATUS", 1.0, 2.0)
        assert status["Motor_ActualSpeed"].mean() == pytest.approx(30.0, abs=0.05)
        assert set(status["Motor_State"]) == {2.0}  # RUNNING


@pytest.mark.parametrize("stack", [0, 3, 8])
def test_fz_mean_and_load_cell_equal_the_stack_weight(db: Any, rig_raw: dict[str, Any], stack: int) -> None:
    with SimRigHost(db, rig_raw, seed=2, stack=stack) as host:
        host.drive(25.0, 3.0)
        weight = _wob(rig_raw, stack)
        dyn = host.decoded("DYN_FZMZ", 1.5, 3.0)
        fz = dyn["Dyn_FzCharge"] / _cal(rig_raw, "dynamometer")["fz_pC_per_N"]
        assert fz.mean() == pytest.approx(weight, rel=3e-3)
        assert 1.0 < fz.std() < 30.0  # noise and dynamics, not a constant
        load = host.decoded("LOADCELL", 1.5, 3.0)
        cal = _cal(rig_raw, "load_cell")
        force = cal["gain_N_per_mV"] * load["Load_Signal"] + cal["offset_N"]
        assert force.mean() == pytest.approx(weight, rel=3e-3)
        # with the motor stopped the rock carries the dead weight exactly
        host.drive(0.0, 1.5)
        dyn = host.decoded("DYN_FZMZ", 4.0, 4.5)
        fz = dyn["Dyn_FzCharge"] / _cal(rig_raw, "dynamometer")["fz_pC_per_N"]
        assert fz.mean() == pytest.approx(weight, rel=3e-3)
        assert abs(host.rig.plant_state().bit_speed_rad_s) < 1e-9


def test_mz_is_the_torque_on_bit(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, seed=3, stack=5) as host:
        host.drive(10.0, 4.0)
        dyn = host.decoded("DYN_FZMZ", 2.0, 4.0)
        mz = dyn["Dyn_MzCharge"] / _cal(rig_raw, "dynamometer")["mz_pC_per_Nm"]
        weight = _wob(rig_raw, 5)
        assert mz.mean() == pytest.approx(host.rig.params.steady_tob_Nm(weight, 10 * RPM), rel=5e-3)


def test_lvdt_position_increases_at_the_rate_of_penetration(db: Any, rig_raw: dict[str, Any]) -> None:
    """Sign convention (config/sim.yaml): the LVDT position grows as the bit drills down."""
    cal = _cal(rig_raw, "lvdt")
    with SimRigHost(db, rig_raw, seed=4, stack=8) as host:
        host.drive(54.0, 6.0)
        lvdt = host.decoded("LVDT", 2.0, 6.0)
        position = cal["gain_m_per_V"] * lvdt["Lvdt_Voltage"] + cal["offset_m"]
        rop = np.polyfit(lvdt["t"], position, 1)[0]
        params = host.rig.params
        expected = params.steady_depth_of_cut_m(_wob(rig_raw, 8)) * 54.0 / 60.0
        assert rop > 0 and rop == pytest.approx(expected, rel=0.05)
        start = load_plant_config()["spindle"]["initial_position_m"]
        assert position[0] > start
    with SimRigHost(db, rig_raw, seed=4, stack=0) as host:  # below 1.10 kN the bit does not cut
        host.drive(54.0, 1.0)
        depth = host.rig.plant_state().axial_position_m
        host.run(2.0)
        assert host.rig.plant_state().axial_position_m == depth
        lvdt = host.decoded("LVDT", 1.0, 3.0)
        position = cal["gain_m_per_V"] * lvdt["Lvdt_Voltage"] + cal["offset_m"]
        assert abs(np.polyfit(lvdt["t"], position, 1)[0]) < 0.02 * expected  # noise only


def test_eddy_probes_see_a_forward_whirl_orbit_at_the_rotation_frequency(db: Any, rig_raw: dict[str, Any]) -> None:
    plant = load_plant_config()
    lat = plant["lateral"]
    cal = _cal(rig_raw, "eddy_probes")
    with SimRigHost(db, rig_raw, seed=5, stack=2) as host:
        host.drive(54.0, 6.0)
        eddy = host.decoded("EDDY_XY", 2.0, 6.0)
        x = cal["x_gain_m_per_V"] * eddy["Eddy_XVoltage"] + cal["x_offset_m"]
        y = cal["y_gain_m_per_V"] * eddy["Eddy_YVoltage"] + cal["y_offset_m"]
        assert x.mean() == pytest.approx(lat["centre_x_m"], abs=3e-6)
        assert y.mean() == pytest.approx(lat["centre_y_m"], abs=3e-6)
        w = 54.0 * RPM
        q = w / lat["natural_frequency_rad_s"]
        radius = lat["imbalance_eccentricity_m"] * q * q / math.sqrt(
            (1 - q * q) ** 2 + (2 * lat["damping_ratio"] * q) ** 2)
        r = np.hypot(x - x.mean(), y - y.mean())
        assert r.mean() == pytest.approx(radius, rel=0.3)
        # dominant frequency of x: the rotation frequency; forward whirl: y lags x by 90 deg
        spectrum = np.abs(np.fft.rfft(x - x.mean()))
        freqs = np.fft.rfftfreq(x.size, d=0.002)
        assert freqs[np.argmax(spectrum)] == pytest.approx(54.0 / 60.0, abs=0.3)
        z = (x - x.mean()) + 1j * (y - y.mean())
        turning = np.unwrap(np.angle(z))
        assert (turning[-1] - turning[0]) / (eddy["t"][-1] - eddy["t"][0]) == pytest.approx(w, rel=0.05)


def test_counters_roll_and_the_dynamometer_pair_shares_one(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw, seed=6) as host:
        host.run(1.2)
        for message in db.messages:
            counter = [s.name for s in message.signals if s.name.endswith("Counter")]
            if message.name == "MOTOR_CMD":
                continue
            values = host.decoded(message.name)[counter[0]]
            assert np.all(np.diff(values) % 256 == 1), message.name
            if len(values) > 256:
                assert values.max() == 255 and values.min() == 0
        fxy = host.decoded("DYN_FXY")
        fzmz = host.decoded("DYN_FZMZ")
        assert np.array_equal(fxy["t"], fzmz["t"])
        assert np.array_equal(fxy["Dyn_Fxy_Counter"], fzmz["Dyn_FzMz_Counter"])
        hb = host.decoded("HB_DYNO")
        assert hb["Dyn_HbState"][0] == 0 and set(hb["Dyn_HbState"][1:]) == {5}  # boot-up, then OPERATIONAL


def test_charge_amplifier_saturation_sets_the_flags(db: Any, rig_raw: dict[str, Any]) -> None:
    raw = copy.deepcopy(rig_raw)
    raw["calibration"]["dynamometer"]["amplifier_range_pC"] = 2000.0  # Fz 850 N = -2975 pC
    with SimRigHost(db, raw, seed=7) as host:
        host.run(0.2)
        dyn = host.decoded("DYN_FZMZ")
        assert set(dyn["Dyn_FzMzSat"]) == {1.0}  # bit 0: Fz
        assert set(dyn["Dyn_FzMz_Status"]) == {3.0}  # SATURATED
        assert np.all(dyn["Dyn_FzCharge"] == -2000.0)
        fxy = host.decoded("DYN_FXY")
        assert set(fxy["Dyn_FxySat"]) == {0.0} and set(fxy["Dyn_Fxy_Status"]) == {0.0}


def test_charge_amplifier_drift_accumulates(db: Any, rig_raw: dict[str, Any]) -> None:
    plant = load_plant_config()
    plant["sensors"]["dynamometer"]["drift_pC_per_s"]["mz"] = 50.0
    with SimRigHost(db, rig_raw, seed=8, plant=plant) as host:
        host.keep = True
        host.run(4.0)
        dyn = host.decoded("DYN_FZMZ")
        slope = np.polyfit(dyn["t"], dyn["Dyn_MzCharge"], 1)[0]
        assert slope == pytest.approx(50.0, rel=0.05)


def test_flexible_shaft_twists_by_the_torque_over_its_stiffness(db: Any, rig_raw: dict[str, Any]) -> None:
    plant = load_plant_config()
    plant["shaft"]["kind"] = "flexible"
    stiffness = plant["shaft"]["flexible"]["stiffness_Nm_per_rad"]
    with SimRigHost(db, rig_raw, seed=9, plant=plant, stack=0) as host:
        host.keep = False
        host.drive(40.0, 12.0)
        host.keep = True
        host.run(4.0)
        top = host.decoded("ENC_TOP")
        bot = host.decoded("ENC_BOT")
        assert bot["EncBot_Speed"].mean() == pytest.approx(40.0 * RPM, rel=0.01)
        cpr = rig_raw["calibration"]["top_encoder"]["counts_per_rev"]
        twist = (np.unwrap(top["EncTop_Count"], period=65536)
                 - np.unwrap(bot["EncBot_Count"], period=65536)) / cpr * 2 * math.pi
        tob = host.rig.params.steady_tob_Nm(_wob(rig_raw, 0), 40.0 * RPM)
        assert twist.mean() == pytest.approx(tob / stiffness, rel=0.03)
