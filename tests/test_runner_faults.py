"""The TOB runner against the simulated rig with faults: interlocks, pauses, every way out of a
run (the motor always ends at zero), Ctrl-C, kill -9 and --resume, invalid protocols.

Checks read the recording's raw frames and decode them with cantools from the DBC, apart from
the drivers the runner used.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import can
import cantools
import pytest
import yaml

from rig.commands.run import CHECKPOINT_NAME, TobRunOptions, run_tob
from rig.errors import ConfigError
from rig.recording.reader import open_recording
from rig.run.results import read_results_json

ROOT = Path(__file__).resolve().parents[1]
DBC = cantools.database.load_file(
    str(ROOT / "config" / "aberdeen.dbc"), database_format="dbc", strict=True
)
RIG = yaml.safe_load((ROOT / "config" / "rig.yaml").read_text())
TOB_LIMIT_NM = RIG["limits"]["tob_Nm"]
MZ_PC_PER_NM = RIG["calibration"]["dynamometer"]["mz_pC_per_Nm"]

SMALL = {
    "plan": "tob",
    "description": "2 stacks x 2 speeds, short windows (runner tests)",
    "stacks": {"n_disks": [0, 6]},
    "speeds_rpm": [15.0, 40.0],
    "order": "ascending",
    "repeats": 1,
    "ramp_rpm_per_s": 40.0,
    "settle": {
        "window_s": 0.5, "check_every_s": 0.25, "min_s": 0.5, "max_s": 8.0,
        "tob": {"tolerance_Nm": 0.5, "tolerance_fraction": 0.05, "slope_Nm_per_s": 2.0},
        "bottom_speed": {"tolerance_rpm": 0.1, "tolerance_fraction": 0.05,
                         "slope_rpm_per_s": 0.5},
    },
    "averaging": {"min_revolutions": 1, "min_s": 1.0, "max_s": 20.0},
    "wob_check": {"settle_s": 0.3, "average_s": 0.3, "tolerance_fraction": 0.05,
                  "absolute_tolerance_fraction": 0.25,
                  "on_fail": "abort"},
    "interlocks": {"on_trip": "continue", "stale_timeout_s": 2.0, "stop_timeout_s": 8.0,
                   "stick_slip_speed_fraction": 0.1, "stick_slip_time_fraction": 0.02},
}


def _protocol(tmp_path: Path, **changes: Any) -> Path:
    doc = json.loads(json.dumps(SMALL))
    for key, value in changes.items():
        section, _, sub = key.partition("__")
        if sub:
            doc[section][sub] = value
        else:
            doc[section] = value
    path = tmp_path / "protocol.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _run(tmp_path: Path, faults: tuple[str, ...] = (), before_run: Any = None, **changes: Any):
    return run_tob(TobRunOptions(
        protocol=str(_protocol(tmp_path, **changes)), out=str(tmp_path / "rec"), live=False,
        faults=list(faults), keyboard=False, quiet=True, before_run=before_run,
    ))


def _events(recording: Path) -> list[dict[str, Any]]:
    with open_recording(recording) as rec:
        return [m for _, m in rec.messages("/events")]


def _decoded(recording: Path, frame_id: int) -> list[tuple[float, dict[str, float]]]:
    out = []
    with open_recording(recording) as rec:
        for msg in rec.frames():
            if msg.arbitration_id == frame_id and not msg.is_error_frame:
                out.append((msg.timestamp, DBC.decode_message(
                    frame_id, msg.data, decode_choices=False)))
    return out


def assert_motor_ended_at_zero(recording: Path) -> None:
    """The last command asks for zero (disabled) and the drive reports zero speed."""
    cmds = _decoded(recording, 0x080)
    assert cmds, "no motor command recorded"
    last_cmd = cmds[-1][1]
    assert last_cmd["MotorCmd_TargetSpeed"] == 0.0 and last_cmd["MotorCmd_Enable"] == 0
    status = _decoded(recording, 0x081)
    assert status and abs(status[-1][1]["Motor_ActualSpeed"]) < 0.5, status[-1]


def _spike_time(outcome: Any, in_step: int) -> float:
    """A sim time inside the averaging of a step from a clean run's results."""
    r = outcome.summary.results[in_step]
    return round(0.5 * (r.window_start_s + r.window_end_s), 3)


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("clean")
    return _run(tmp)


def test_clean_small_run(clean: Any) -> None:
    s = clean.summary
    assert clean.status == "finished" and s.steps == 4 and s.tripped == 0
    kinds = [e["kind"] for e in _events(clean.recording)]
    assert kinds[0] == "run_started" and kinds[-1] == "run_ended"
    assert kinds.count("step_done") == 4 and kinds.count("stack_changed") == 2
    assert kinds.count("wob_checked") == 2 and "checkpoint" in kinds
    assert_motor_ended_at_zero(clean.recording)


def test_disk_change_only_with_motor_stopped(clean: Any) -> None:
    events = _events(clean.recording)
    status = _decoded(clean.recording, 0x081)
    for e in events:
        if e["kind"] == "stack_changed":
            before = [d for t, d in status if t <= e["t_s"]]
            assert before and abs(before[-1]["Motor_ActualSpeed"]) < 0.5
        if e["kind"] == "wob_checked":
            assert e["ok"] and abs(e["wob_static_mean_N"] - e["wob_nominal_N"]) <= (
                0.05 * e["wob_nominal_N"]
            )


def test_torque_spike_stops_within_20ms_and_marks_the_step(tmp_path: Path, clean: Any) -> None:
    t_spike = _spike_time(clean, 1)
    out = _run(tmp_path, faults=(f"torque_spike@{t_spike}",))
    assert out.status == "tripped" and out.exit_code == 3  # finished, with a tripped step
    results = out.summary.results
    assert [r.tripped for r in results] == [False, True, False, False]
    # independently: the first sample over a limit (dynamometer Mz or motor torque: the spike
    # is physical, both see it) and the first quick-stop command after it
    over_dyn = [t for t, d in _decoded(out.recording, 0x101)
                if abs(d["Dyn_MzCharge"] / MZ_PC_PER_NM) > TOB_LIMIT_NM]
    over_motor = [t for t, d in _decoded(out.recording, 0x081)
                  if abs(d["Motor_Torque"]) > RIG["limits"]["motor_torque_Nm"]]
    assert over_dyn, "the spike never went over the limit"
    first = min(over_dyn[:1] + over_motor[:1])
    assert first >= t_spike - 1e-9
    stops = [t for t, d in _decoded(out.recording, 0x080)
             if d["MotorCmd_QuickStop"] == 1 and t >= t_spike]
    assert stops and first - 1e-9 <= stops[0] <= first + 0.020, (first, stops[:1])
    tripped = [e for e in _events(out.recording) if e["kind"] == "interlock_tripped"]
    assert tripped and tripped[0]["signal"] in ("tob_Nm", "motor_torque_Nm")
    assert abs(tripped[0]["t_s"] - first) < 0.0015
    assert tripped[0]["stop_commanded_t_s"] - tripped[0]["t_s"] <= 0.020
    # on_trip: continue waits: the next step is commanded only after the hold-off (2 s by
    # default) with every limit clear and the motor at zero
    cleared = next(e for e in _events(out.recording) if e["kind"] == "interlock_cleared")
    last_over = max(over_dyn[-1:] + over_motor[-1:])
    moving = [t for t, d in _decoded(out.recording, 0x080)
              if t > stops[0] and d["MotorCmd_Enable"] == 1 and d["MotorCmd_TargetSpeed"] != 0]
    assert moving and moving[0] >= last_over + 2.0 - 1e-6
    assert moving[0] >= cleared["clear_since_s"] + 2.0 - 1e-6
    zero = [t for t, d in _decoded(out.recording, 0x081)
            if stops[0] <= t <= moving[0] and abs(d["Motor_ActualSpeed"]) < 0.2]
    assert zero and zero[0] < moving[0] - 2.0 + 1e-6
    assert_motor_ended_at_zero(out.recording)


def test_trip_with_on_trip_abort_ends_at_zero(tmp_path: Path, clean: Any) -> None:
    t_spike = _spike_time(clean, 1)
    out = _run(tmp_path, faults=(f"torque_spike@{t_spike}",), interlocks__on_trip="abort")
    assert out.status == "aborted" and "TOB" in out.reason and out.exit_code == 4
    assert out.summary.steps == 2 and out.summary.results[-1].tripped
    assert_motor_ended_at_zero(out.recording)


def test_silent_device_pauses_and_the_run_resumes(tmp_path: Path, clean: Any) -> None:
    t = _spike_time(clean, 2)
    out = _run(tmp_path, faults=(f"silent_node@{t}:0.8:dynamometer",))
    assert out.status == "finished", out.reason
    kinds = [e["kind"] for e in _events(out.recording)]
    assert "paused" in kinds and "resumed" in kinds
    assert kinds.index("paused") < kinds.index("resumed")
    assert out.summary.steps == 4 and out.summary.tripped == 0
    # the interrupted step was run again from its start: its window begins after the silence
    assert out.summary.results[2].window_start_s > t + 0.8
    assert_motor_ended_at_zero(out.recording)


def test_device_silent_too_long_aborts_safely(tmp_path: Path, clean: Any) -> None:
    t = _spike_time(clean, 1)
    out = _run(tmp_path, faults=(f"silent_node@{t}:30:bottom_encoder",))
    assert out.status == "aborted" and "stale" in out.reason
    assert_motor_ended_at_zero(out.recording)


def test_motor_fault_aborts_safely(tmp_path: Path, clean: Any) -> None:
    t = _spike_time(clean, 1)
    out = _run(tmp_path, faults=(f"bus_off@{t}:0.3:motor",))
    assert out.status == "aborted"
    assert_motor_ended_at_zero(out.recording)


def test_wob_check_failure_aborts_before_the_motor_turns(tmp_path: Path) -> None:
    out = _run(tmp_path, wob_check__tolerance_fraction=1e-7)
    assert out.status == "aborted" and "static WOB" in out.reason
    assert out.summary.steps == 0
    cmds = _decoded(out.recording, 0x080)
    assert all(d["MotorCmd_TargetSpeed"] == 0.0 for _, d in cmds)


def test_ctrl_c_stops_safely_then_resume_finishes(tmp_path: Path, clean: Any) -> None:
    t_stop = _spike_time(clean, 2)

    def interrupt_at(handle: Any, session: Any) -> None:
        fired = []

        def tick(now: float) -> None:  # one Ctrl-C, as from the keyboard
            if now >= t_stop and not fired:
                fired.append(now)
                raise KeyboardInterrupt

        remove = session.on_tick(tick)
        handle._remove_tick = remove

    first = _run(tmp_path, before_run=interrupt_at)
    assert first.status == "interrupted" and first.exit_code == 130
    assert first.summary.steps == 2
    assert_motor_ended_at_zero(first.recording)
    checkpoint = json.loads((first.recording_dir / CHECKPOINT_NAME).read_text())
    assert checkpoint["status"] == "interrupted" and len(checkpoint["done_steps"]) == 2
    second = run_tob(TobRunOptions(resume=str(first.recording_dir), out=str(tmp_path / "rec"),
                                   live=False, keyboard=False))
    assert second.status == "finished" and second.session == first.session
    assert second.recording_dir != first.recording_dir
    _, steps = read_results_json(second.results_json)
    assert [s.step_id for s in steps] == [r.step_id for r in clean.summary.results]
    with open_recording(second.recording) as rec:
        meta = rec.metadata()
    assert first.session in json.dumps(meta["session"])
    started = [e for e in _events(second.recording) if e["kind"] == "step_started"]
    assert len(started) == 2  # only the steps not finished before


def test_killed_run_finishes_with_resume(tmp_path: Path) -> None:
    protocol = _protocol(tmp_path)
    out_dir = tmp_path / "rec"
    cmd = [sys.executable, "-m", "rig.cli", "run", "tob", "--protocol", str(protocol),
           "--out", str(out_dir), "--no-live", "--quiet"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        checkpoint = None
        while time.monotonic() < deadline and proc.poll() is None:
            found = list(out_dir.glob(f"*/{CHECKPOINT_NAME}"))
            if found:
                try:
                    doc = json.loads(found[0].read_text())
                except ValueError:
                    doc = {"done_steps": []}
                if len(doc["done_steps"]) >= 2:
                    checkpoint = found[0]
                    break
            time.sleep(0.02)
        assert checkpoint is not None, "the run never reached its second step"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    second = subprocess.run(cmd[:5] + ["--resume", str(checkpoint.parent), "--out",
                                       str(out_dir), "--no-live", "--json"],
                            cwd=ROOT, capture_output=True, text=True, timeout=180, check=False)
    assert second.returncode == 0, second.stderr
    doc = json.loads(second.stdout)
    assert doc["session"] == json.loads(checkpoint.read_text())["session"]
    _, steps = read_results_json(doc["results_json"])
    assert len(steps) == 4 and len({s.step_id for s in steps}) == 4
    assert_motor_ended_at_zero(Path(doc["recording"]))


def test_invalid_protocol_never_moves_the_motor(tmp_path: Path) -> None:
    bad = _protocol(tmp_path, speeds_rpm=[15.0, 5000.0])  # over the rig's 1370 rpm
    channel = f"tob-invalid-{os.getpid()}"
    watcher = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        with pytest.raises(ConfigError, match=r"speeds_rpm\[1\]"):
            run_tob(TobRunOptions(protocol=str(bad), bus=f"virtual:{channel}",
                                  out=str(tmp_path / "rec"), live=False, keyboard=False))
        assert watcher.recv(timeout=0.2) is None  # not a single frame was sent
    finally:
        watcher.shutdown()
    assert not (tmp_path / "rec").exists()  # nothing was opened or written
    cli = subprocess.run([sys.executable, "-m", "rig.cli", "run", "tob", "--protocol", str(bad),
                          "--out", str(tmp_path / "rec")], cwd=ROOT, capture_output=True,
                         text=True, timeout=60, check=False)
    assert cli.returncode == 2 and "speeds_rpm[1]" in cli.stderr
    assert "Traceback" not in cli.stderr


def test_realtime_run_with_the_builtin_sim(tmp_path: Path) -> None:
    """--realtime: the simulated rig paces itself to the wall clock on a private virtual bus,
    the session runs a Notifier thread and the motor heartbeat with send_periodic."""
    if os.getloadavg()[0] > (os.cpu_count() or 1):
        pytest.skip("machine busier than its cores: real-time pacing (200 ms drive watchdog) "
                    "cannot be judged")
    protocol = _protocol(tmp_path, stacks={"n_disks": [3]}, speeds_rpm=[30.0],
                         averaging={"min_revolutions": 1, "min_s": 0.5, "max_s": 10.0})
    t0 = time.monotonic()
    out = run_tob(TobRunOptions(protocol=str(protocol), out=str(tmp_path / "rec"), live=False,
                                realtime=True, keyboard=False, quiet=True))
    wall = time.monotonic() - t0
    assert out.status == "finished", out.reason
    (result,) = out.summary.results
    assert result.revolutions == 1.0 and result.speed_cmd_rpm == 30.0
    # 1 turn at 30 rpm is 2 s: in real time the run cannot be much faster than its sim time
    assert out.summary.duration_sim_s >= 2.0 and wall >= 0.9 * out.summary.duration_sim_s
    assert_motor_ended_at_zero(out.recording)


def test_spindle_near_the_end_of_travel_stops_the_step(tmp_path: Path) -> None:
    """The spindle starts 0.03 mm before the 215 mm stop line (220 mm travel, 5 mm margin):
    drilling takes it over during the step; the simulated rig has no spindle reset, so the
    run aborts, with the motor at zero."""
    plant = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    plant["spindle"]["initial_position_m"] = 0.21497
    plant_path = tmp_path / "sim.yaml"
    plant_path.write_text(yaml.safe_dump(plant))
    protocol = _protocol(tmp_path, stacks={"n_disks": [8]}, speeds_rpm=[54.0],
                         averaging={"min_revolutions": 1, "min_s": 30.0, "max_s": 60.0})
    out = run_tob(TobRunOptions(protocol=str(protocol), plant=str(plant_path),
                                out=str(tmp_path / "rec"), live=False, keyboard=False))
    assert out.status == "aborted" and "spindle" in out.reason
    (result,) = out.summary.results
    assert result.tripped and "spindle" in result.trip_reason
    trip = next(e for e in _events(out.recording) if e["kind"] == "interlock_tripped")
    assert trip["signal"] == "spindle_position_m" and trip["value"] > 0.215
    started = next(e for e in _events(out.recording) if e["kind"] == "step_started")
    assert trip["t_s"] > started["t_s"]
    assert_motor_ended_at_zero(out.recording)
