"""Interoperability with can-utils on a real SocketCAN vcan0.

- ``candump -L`` captures the simulated rig's traffic; the capture decoded with the DBC by
  cantools (not by our codec) and the calibration of rig.yaml gives what the drivers decoded;
- a motor command sent with ``cansend`` (frames encoded by cantools) drives the simulated motor;
- ``rig replay --to-bus socketcan:vcan0`` reproduces a recording frame for frame under candump,
  without the motor commands unless ``--allow-actuation``.
"""

from __future__ import annotations

import math
import subprocess
import time
from pathlib import Path
from typing import Any

import can
import pytest

from tests.socketcan_support import (
    BUS_SPEC,
    IN_GUEST,
    SLOWDOWN,
    Candump,
    VcanRig,
    cansend,
    quiet_vcan0,  # noqa: F401  (fixture)
    rig_executable,
    socketcan_ci_guard,  # noqa: F401  (autouse: a skip fails under CI=true)
    vcan_sim,  # noqa: F401  (fixture)
)

pytestmark = pytest.mark.socketcan

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
MOTOR_CMD_ID = 0x080


def _expected_from_capture(frames: list[can.Message], db: Any, cal: dict[str, Any]
                           ) -> dict[str, list[tuple[int, dict[str, float]]]]:
    """device -> [(counter, physical values)] in capture order, decoded with cantools."""
    dyn, lvdt, eddy, load = (cal["dynamometer"], cal["lvdt"], cal["eddy_probes"],
                             cal["load_cell"])
    fxy: dict[int, dict[str, float]] = {}
    out: dict[str, list[tuple[int, dict[str, float]]]] = {}

    def put(device: str, counter: int, t: float, values: dict[str, float]) -> None:
        out.setdefault(device, []).append((counter, values))

    for msg in frames:
        if msg.is_error_frame or msg.is_extended_id:
            continue
        try:
            message = db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            continue
        v = message.decode(bytes(msg.data), decode_choices=False)
        name, t = message.name, msg.timestamp
        if name == "DYN_FXY":
            fxy[int(v["Dyn_Fxy_Counter"])] = {"fx_N": v["Dyn_FxCharge"] / dyn["fx_pC_per_N"],
                                              "fy_N": v["Dyn_FyCharge"] / dyn["fy_pC_per_N"]}
        elif name == "DYN_FZMZ":
            counter = int(v["Dyn_FzMz_Counter"])
            put("dynamometer", counter, t, {
                "fz_N": v["Dyn_FzCharge"] / dyn["fz_pC_per_N"],
                "mz_Nm": v["Dyn_MzCharge"] / dyn["mz_pC_per_Nm"], **fxy.get(counter, {})})
        elif name == "LVDT":
            put("lvdt", int(v["Lvdt_Counter"]), t,
                {"position_m": lvdt["gain_m_per_V"] * v["Lvdt_Voltage"] + lvdt["offset_m"]})
        elif name == "EDDY_XY":
            put("eddy_probes", int(v["Eddy_Counter"]), t, {
                "x_m": eddy["x_gain_m_per_V"] * v["Eddy_XVoltage"] + eddy["x_offset_m"],
                "y_m": eddy["y_gain_m_per_V"] * v["Eddy_YVoltage"] + eddy["y_offset_m"]})
        elif name == "LOADCELL":
            put("load_cell", int(v["Load_Counter"]), t,
                {"force_N": load["gain_N_per_mV"] * v["Load_Signal"] + load["offset_N"]})
        elif name == "ENC_TOP":
            put("top_encoder", int(v["EncTop_Counter"]), t, {"speed_rad_s": v["EncTop_Speed"]})
        elif name == "ENC_BOT":
            put("bottom_encoder", int(v["EncBot_Counter"]), t,
                {"speed_rad_s": v["EncBot_Speed"]})
        elif name == "MOTOR_STATUS":
            put("motor", int(v["Motor_Counter"]), t, {
                "speed_rad_s": v["Motor_ActualSpeed"] / RPM_PER_RAD_S,
                "torque_Nm": v["Motor_Torque"]})
    return out


def _same(sample: Any, counter: int, values: dict[str, float]) -> bool:
    """Is ``sample`` the captured frame's sample (same counter, every value to 1e-9)?"""
    return sample.counter == counter and all(
        math.isclose(getattr(sample, field), value, rel_tol=1e-9, abs_tol=1e-12)
        for field, value in values.items())


def test_candump_capture_decoded_with_the_dbc_matches_the_drivers(vcan_sim: Any,  # noqa: F811
                                                                  tmp_path: Path) -> None:
    devices = ("dynamometer", "lvdt", "eddy_probes", "load_cell", "top_encoder",
               "bottom_encoder", "motor")
    with VcanRig(vcan_sim) as rig, Candump(tmp_path / "rig.log") as dump:
        samples: dict[str, list[Any]] = {name: [] for name in devices}
        removers = [rig.drivers[name].subscribe(samples[name].append) for name in devices]
        rig.motor.enable()
        rig.motor.set_speed_rpm(20.0)
        rig.sleep(0.6)
        for remove in removers:
            remove()
        rig.motor.set_speed_rpm(0.0)
    expected = _expected_from_capture(dump.frames, rig.db, rig.config.raw["calibration"])
    for name in devices:
        got = samples[name]
        assert len(got) > 10, f"{name}: too few samples"
        # in bus order: a socket delivers frames in order, and the drivers' socket may lose
        # some under load but never reorders; receive times are not compared (in a starved
        # guest each socket's copy is stamped when that process reads it, seconds apart)
        captured = expected.get(name, [])
        at = 0
        unmatched: list[int] = []
        without_fxy = 0
        for sample in got:
            k = at
            while k < len(captured) and not _same(sample, *captured[k]):
                k += 1
            if (k == len(captured) and name == "dynamometer" and math.isnan(sample.fx_N)
                    and math.isnan(sample.fy_N)):
                # its DYN_FXY did not reach the drivers' socket (Fx/Fy NaN, as documented):
                # the DYN_FZMZ values must still be the capture's
                k = at
                while k < len(captured) and not _same(sample, captured[k][0], {
                        f: v for f, v in captured[k][1].items() if f in ("fz_N", "mz_Nm")}):
                    k += 1
                without_fxy += k < len(captured)
            if k == len(captured):
                unmatched.append(sample.counter)
                continue
            at = k + 1
        # a sample may miss from the capture only where candump said it lost frames
        assert len(unmatched) <= dump.dropped, (
            f"{name}: {len(unmatched)} of {len(got)} samples not in the capture in bus order "
            f"with the same counter and values (candump lost {dump.dropped} frames); "
            f"counters: {unmatched[:8]}")
        # and one lacks its DYN_FXY only where the driver counted that frame lost (a starved
        # guest's socket drops frames; the drivers' counter check must have seen each)
        assert without_fxy <= rig.drivers[name].health.lost, (
            f"{name}: {without_fxy} samples without their DYN_FXY, the driver counted "
            f"{rig.drivers[name].health.lost} frames lost")
    # the motor really turned: the values compared were not all zeros
    assert max(s.speed_rad_s for s in samples["top_encoder"]) * RPM_PER_RAD_S > 5.0


def _motor_cmd(db: Any, target_rpm: float, enable: bool, heartbeat: int) -> str:
    message = db.get_message_by_name("MOTOR_CMD")
    data = message.encode({"MotorCmd_TargetSpeed": target_rpm, "MotorCmd_Enable": int(enable),
                           "MotorCmd_QuickStop": 0, "MotorCmd_FaultReset": 1,
                           "MotorCmd_Accel": 120.0, "MotorCmd_Heartbeat": heartbeat},
                          scaling=True, strict=True)
    return f"{MOTOR_CMD_ID:03X}#{data.hex().upper()}"


def test_cansend_motor_command_drives_the_simulated_motor(vcan_sim: Any) -> None:  # noqa: F811
    """No host driver sends anything (control=False): cansend is the only commander."""
    with VcanRig(vcan_sim, control=False) as rig:
        motor = rig.motor
        heartbeat = 0

        def command_until(target: float, enable: bool, done: Any, timeout_rig_s: float) -> bool:
            nonlocal heartbeat
            end = rig.now() + timeout_rig_s
            while rig.now() < end:
                heartbeat = (heartbeat + 1) % 256
                cansend(_motor_cmd(rig.db, target, enable, heartbeat))
                if done():
                    return True
                rig.sleep(0.02)
            return False

        assert command_until(25.0, True, lambda: motor.latest is not None
                             and abs(motor.latest.speed_rpm - 25.0) < 1.0, 3.0)
        assert rig.drivers.top_encoder.latest.speed_rpm == pytest.approx(25.0, abs=1.5)
        assert motor.health.commands_seen > 0  # the driver saw another sender's commands
        assert command_until(0.0, False, lambda: abs(motor.latest.speed_rpm) < 0.5, 3.0)


def _make_recording(path: Path) -> Path:
    """A short recording of the in-process simulated rig (accelerated) with motor commands."""
    from rig.recording.writer import record_session
    from rig.session.core import Session

    with Session("sim", seed=2) as session:
        record_session(session, path)
        session.motor.enable()
        session.motor.set_speed_rpm(10.0)
        session.sleep(0.25)
    return path


def _replay(recording: Path, *extra: str) -> str:
    """``rig replay REC --to-bus socketcan:vcan0``: a process of its own, but in the guest
    the CLI's ``main`` in this process (a second interpreter costs a minute there)."""
    args = ["replay", str(recording), "--to-bus", BUS_SPEC, *extra]
    if IN_GUEST:
        from contextlib import redirect_stderr, redirect_stdout
        from io import StringIO

        from rig.cli import main

        out = StringIO()
        with redirect_stdout(out), redirect_stderr(out):
            assert main(args) == 0, out.getvalue()
        return out.getvalue()
    result = subprocess.run([*rig_executable(), *args], capture_output=True, text=True,
                            timeout=120, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout + result.stderr


def test_replay_to_bus_reproduces_the_recording_frame_for_frame(quiet_vcan0: None,  # noqa: F811
                                                                tmp_path: Path) -> None:
    from rig.recording.reader import open_recording

    recording = _make_recording(tmp_path / "short.mcap")
    with open_recording(recording) as rec:
        recorded = [m for m in rec.frames() if not m.is_error_frame]
    commands = [m for m in recorded if m.arbitration_id == MOTOR_CMD_ID]
    assert commands and len(recorded) > 500
    with Candump(tmp_path / "replay.log") as dump:
        start = time.monotonic()
        output = _replay(recording)
        wall_s = time.monotonic() - start
    expected = [(m.arbitration_id, bytes(m.data)) for m in recorded
                if m.arbitration_id != MOTOR_CMD_ID]
    captured = [(m.arbitration_id, bytes(m.data)) for m in dump.frames if not m.is_error_frame]
    assert captured == expected
    assert "refused" in output and str(len(commands)) in output
    span = recorded[-1].timestamp - recorded[0].timestamp
    assert dump.frames[-1].timestamp - dump.frames[0].timestamp >= 0.9 * span  # paced, speed 1
    assert wall_s < 30 * SLOWDOWN

    with Candump(tmp_path / "actuate.log") as dump:
        _replay(recording, "--allow-actuation", "--speed", "4")
    assert [(m.arbitration_id, bytes(m.data)) for m in dump.frames] == \
        [(m.arbitration_id, bytes(m.data)) for m in recorded]
