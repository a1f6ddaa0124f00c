"""The run engine beyond the TOB plan: gen.send replies, unknown messages, the spin-up plan,
required and optional sinks, up-front validation, and SIGTERM/SIGHUP to ``rig run tob`` and
``rig record``. Checks read the recorded raw frames (``tests/engine_frames.py``)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from rig.commands.run import CHECKPOINT_NAME
from rig.commands.run_spinup import SpinupOptions, run_spinup
from rig.config.rig import load_rig_config
from rig.errors import RigError
from rig.plans.messages import Interrupted, Msg, Note, ReadMotor, SetMotorSpeed, Sleep
from rig.plans.spinup import load_spinup_config, spinup_plan
from rig.recording.reader import open_recording
from rig.run.engine import DriverMotorControl, ListSink, RunEngine, Sinks, TripPolicy
from rig.run.operator import Operator
from rig.run.results import read_results_json
from rig.run.suspenders import build_suspenders
from rig.session.core import Session
from tests.engine_frames import last_command_is_zero_and_disabled, read_run, violations
from tests.test_runner_faults import SMALL

ROOT = Path(__file__).resolve().parents[1]
SPINUP = ROOT / "config" / "protocols" / "spinup.yaml"


def _engine(session: Session, sinks: Sinks | None = None, operator: Any = None,
            **policy: Any) -> RunEngine:
    motor = DriverMotorControl(session.drivers.motor, session.db)
    drivers = dict(session.drivers.drivers)
    return RunEngine(
        session.clock, motor, drivers=drivers,
        suspenders=build_suspenders(None, load_rig_config().limits, devices=("motor",), stale_timeout_s=2.0,
                                    fault_code=motor.fault_code),
        policy=TripPolicy(**policy), sinks=sinks, required_devices=("motor",),
        operator=operator,
    )


# --------------------------------------------------------------------------- the engine


def test_replies_are_sent_into_the_plan_and_unknown_messages_are_errors() -> None:
    class Unheard(Msg):
        __slots__ = ()

    replies: list[Any] = []

    def plan() -> Any:
        replies.append((yield SetMotorSpeed(30.0, 60.0)))
        replies.append((yield Sleep(1.5)))
        replies.append((yield ReadMotor()))
        yield Unheard()
        replies.append("never")

    with Session("sim") as session:
        engine = _engine(session, Sinks(optional=[ListSink()]))
        with pytest.raises(RigError, match="Unheard"):
            engine.run(plan())
        assert engine.outcome is not None and engine.outcome.status == "aborted"
        assert "Unheard" in engine.outcome.reason
        assert replies[:2] == [None, False] and abs(replies[2] - 30.0) < 1.0
        assert replies[3:] == []
        assert session.drivers.motor.command.enable is False  # the cleanup ran


def test_a_trip_is_the_reply_after_the_hold_off(tmp_path: Path) -> None:
    got: list[Any] = []

    def plan() -> Any:
        yield SetMotorSpeed(40.0, 60.0)
        got.append((yield Sleep(3.0)))
        got.append(ListSink)  # marks: the plan went on after the trip
        yield Note("after the trip")

    sink = ListSink()
    with Session("sim", faults=["torque_spike@1.5:0.4"]) as session:
        engine = _engine(session, Sinks(required=[sink]), hold_off_s=1.0)
        out = engine.run(plan())
    assert out.status == "tripped" and out.exit_code == 3
    assert isinstance(got[0], Interrupted) and not got[0].restart
    assert got[0].trip.signal in ("tob_Nm", "motor_torque_Nm")
    kinds = [e["kind"] for e in sink.events]
    assert kinds.index("interlock_tripped") < kinds.index("interlock_cleared") \
        < kinds.index("operator_note")
    cleared = next(e for e in sink.events if e["kind"] == "interlock_cleared")
    assert cleared["t_s"] - cleared["clear_since_s"] >= 1.0 - 1e-9


class FakeTerminalOperator(Operator):
    """Answers the restart question after 0.5 s (as a person would), yes or no."""

    def __init__(self, session: Session, answer: bool) -> None:
        self.session, self.answer, self.asked = session, answer, []

    def confirm_restart(self, reason: str) -> bool:
        self.asked.append(self.session.now())
        self.session.sleep(0.5)  # the bus is kept fed meanwhile
        return self.answer


@pytest.mark.parametrize("answer", [True, False])
def test_the_operator_confirms_before_the_motor_is_enabled_again(answer: bool) -> None:
    sink = ListSink()
    with Session("sim", faults=["torque_spike@1.5:0.4"]) as session:
        operator = FakeTerminalOperator(session, answer)
        engine = _engine(session, Sinks(required=[sink]), operator=operator, hold_off_s=1.0)
        sent: list[tuple[float, Any]] = []
        session.drivers.motor.on_sent(lambda msg: sent.append((msg.timestamp, msg)))
        out = engine.run(_spin_plan())
    assert len(operator.asked) == 1
    trip = next(e for e in sink.events if e["kind"] == "interlock_tripped")
    assert operator.asked[0] >= trip["t_s"] + 1.0
    if answer:
        assert out.status == "tripped"
    else:
        assert out.status == "aborted" and "did not confirm" in out.reason
    from tests.engine_frames import DBC

    moving = [t for t, m in sent if t > trip["t_s"] + 0.02
              and (d := DBC.decode_message(0x080, m.data))["MotorCmd_Enable"]
              and d["MotorCmd_TargetSpeed"] != 0]
    assert (moving and moving[0] >= operator.asked[0] + 0.5) if answer else not moving


# --------------------------------------------------------------------------- sinks


class FakeFailingSink(ListSink):
    def __init__(self, after: int) -> None:
        super().__init__()
        self.after = after

    def event(self, kind: str, t_s: float | None = None, **fields: Any) -> None:
        if len(self.events) >= self.after:
            raise OSError("disk full")
        super().event(kind, t_s, **fields)


def _spin_plan() -> Any:
    yield SetMotorSpeed(30.0, 60.0)
    for _ in range(4):
        if isinstance((yield Sleep(0.5)), Interrupted):
            yield SetMotorSpeed(30.0, 60.0)
            yield Sleep(0.5)
        yield Note("spinning")


def test_a_required_sink_failing_stops_the_run_safely() -> None:
    witness = ListSink()
    with Session("sim") as session:
        engine = _engine(session, Sinks(required=[FakeFailingSink(after=3)],
                                        optional=[witness]))
        out = engine.run(_spin_plan())
        speed = session.drivers.motor.latest.speed_rpm
    assert out.status == "aborted" and "disk full" in out.reason and out.exit_code == 4
    assert out.motor_stopped and abs(speed) < 0.5
    assert witness.events[-1]["kind"] != "run_ended"  # nothing after the required one failed


def test_an_optional_sink_failing_only_warns(caplog: pytest.LogCaptureFixture) -> None:
    recorder = ListSink()
    with Session("sim") as session:
        engine = _engine(session, Sinks(required=[recorder],
                                        optional=[FakeFailingSink(after=1)]))
        out = engine.run(_spin_plan())
    assert out.status == "finished"
    assert recorder.events[-1]["kind"] == "run_ended"
    assert "optional sink FakeFailingSink failed" in caplog.text


# --------------------------------------------------------------------------- spin-up plan


def test_spinup_plan_dry_run() -> None:
    cfg = load_spinup_config(SPINUP)
    kinds = [type(m).__name__ for m in spinup_plan(cfg)]
    assert kinds == ["SetMotorSpeed", "Sleep", "ReadMotor", "Note"] * 3 + ["StopMotor"]


def test_spinup_check_on_the_simulated_rig(tmp_path: Path) -> None:
    out = run_spinup(SpinupOptions(protocol=str(SPINUP), out=str(tmp_path)))
    assert out.status == "finished" and out.exit_code == 0
    assert [p.speed_cmd_rpm for p in out.points] == [10.0, 30.0, 54.0]
    assert all(p.ok for p in out.points)
    run = read_run(out.recording)
    targets = {t for _, en, _, t in run.commands if en}
    assert {10.0, 30.0, 54.0} <= targets
    assert last_command_is_zero_and_disabled(run)
    notes = [e["text"] for e in run.events if e["kind"] == "operator_note"]
    assert len(notes) == 3 and all("ok" in n for n in notes)


def test_spinup_check_stops_at_a_trip(tmp_path: Path) -> None:
    out = run_spinup(SpinupOptions(protocol=str(SPINUP), out=str(tmp_path),
                                   faults=["torque_spike@3"]))
    assert out.status == "aborted" and out.exit_code == 4 and "TOB" in out.reason
    run = read_run(out.recording)
    assert not violations(run, hold_off_s=2.0)
    assert last_command_is_zero_and_disabled(run)


# --------------------------------------------------------------------------- validation


def _write_protocol(tmp_path: Path, **changes: Any) -> Path:
    doc = json.loads(json.dumps(SMALL))
    doc.update(changes)
    path = tmp_path / "protocol.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout, check=False)


def test_a_million_repeats_is_refused_with_flat_memory(tmp_path: Path) -> None:
    protocol = _write_protocol(tmp_path, repeats=1_000_000)
    # the child reports its own peak, VmHWM of its own address space (getrusage's ru_maxrss
    # would carry this big pytest process's size over fork/exec, RUSAGE_CHILDREN the largest
    # child the suite ever ran)
    report = tmp_path / "maxrss"
    code = ("import atexit, sys\n"
            "def peak():\n"
            "    for line in open('/proc/self/status'):\n"
            "        if line.startswith('VmHWM:'):\n"
            "            return line.split()[1]\n"
            f"atexit.register(lambda: open({str(report)!r}, 'w').write(peak()))\n"
            "from rig.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")
    cli = subprocess.run([sys.executable, "-c", code, "run", "tob", "--protocol", str(protocol),
                          "--out", str(tmp_path / "rec")], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=False)
    assert cli.returncode == 2, cli.stderr
    assert f"{protocol}: repeats: expected at most" in cli.stderr
    assert "found 1000000" in cli.stderr and "Traceback" not in cli.stderr
    rss_kb = int(report.read_text())
    assert 0 < rss_kb < 500 * 1024  # kB
    assert not (tmp_path / "rec").exists()


def test_a_ramp_too_slow_for_the_stop_timeout_is_refused(tmp_path: Path) -> None:
    protocol = _write_protocol(tmp_path, ramp_rpm_per_s=5.0, speeds_rpm=[15.0, 54.0])
    cli = _cli("run", "tob", "--protocol", str(protocol), "--out", str(tmp_path / "rec"))
    assert cli.returncode == 2
    line = cli.stderr.strip().splitlines()[-1]
    assert f"{protocol}: ramp_rpm_per_s: expected a ramp >=" in line and "found 5.0" in line


@pytest.mark.parametrize("edit, key", [
    (lambda rig: rig["devices"].pop("motor"), "devices.motor"),
    (lambda rig: rig["limits"]["speed_rpm"].__setitem__("max", 2000.0), "limits.speed_rpm.max"),
])
def test_a_rig_config_the_plan_cannot_use_is_refused(tmp_path: Path, edit: Any,
                                                    key: str) -> None:
    rig = yaml.safe_load((ROOT / "config" / "rig.yaml").read_text())
    edit(rig)
    rig["dbc"] = str(ROOT / "config" / "aberdeen.dbc")
    path = tmp_path / "my-rig.yaml"
    path.write_text(yaml.safe_dump(rig, sort_keys=False))
    cli = _cli("run", "tob", "--rig", str(path), "--protocol", str(_write_protocol(tmp_path)),
               "--out", str(tmp_path / "rec"))
    assert cli.returncode == 2, cli.stderr
    assert f"{path}: {key}: expected" in cli.stderr and "Traceback" not in cli.stderr
    assert not (tmp_path / "rec").exists()


def test_quiet_still_says_why_a_run_aborted(tmp_path: Path) -> None:
    protocol = _write_protocol(tmp_path, interlocks={**SMALL["interlocks"], "on_trip": "abort"})
    cli = _cli("run", "tob", "--protocol", str(protocol), "--out", str(tmp_path / "rec"),
               "--no-live", "--quiet", "--fault", "torque_spike@8")
    assert cli.returncode == 4
    assert cli.stderr.strip().splitlines()[-1].startswith("rig run tob: aborted: ")


# --------------------------------------------------------------------------- signals


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_a_stop_signal_is_handled_like_ctrl_c(tmp_path: Path, signum: int) -> None:
    out_dir = tmp_path / "rec"
    cmd = [sys.executable, "-m", "rig.cli", "run", "tob", "--protocol",
           str(_write_protocol(tmp_path)), "--out", str(out_dir), "--no-live", "--json"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            found = list(out_dir.glob(f"*/{CHECKPOINT_NAME}"))
            try:
                if found and json.loads(found[0].read_text())["done_steps"]:
                    break
            except (ValueError, KeyError):
                pass
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before the signal"
        os.kill(proc.pid, signum)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + signum, stderr
    doc = json.loads(stdout)
    assert doc["status"] == "interrupted" and signal.Signals(signum).name in doc["reason"]
    _, steps = read_results_json(doc["results_json"])  # results written
    assert 1 <= len(steps) < 4
    run = read_run(doc["recording"])  # recording finished and readable
    assert run.events[-1]["kind"] == "run_ended" and run.events[-1]["status"] == "interrupted"
    assert last_command_is_zero_and_disabled(run)
    assert abs(run.motor_speed[-1][1]) < 0.5
    checkpoint = json.loads((Path(doc["recording"]).parent / CHECKPOINT_NAME).read_text())
    assert checkpoint["status"] == "interrupted"


def test_rig_record_finishes_its_file_on_sigterm(tmp_path: Path) -> None:
    out = tmp_path / "bus.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "record", "--bus", "sim",
                             "--duration", "600", "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (out.exists() and out.stat().st_size > 4096):
            time.sleep(0.05)
        time.sleep(0.5)
        os.kill(proc.pid, signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 143, stderr
    assert "(interrupted)" in stdout
    with open_recording(out) as rec:
        assert rec.frame_count() > 0


# --------------------------------------------------------------------------- suspenders config


def test_motor_fault_state_comes_from_the_dbc_val_table() -> None:
    from rig.config.rig import load_rig_config
    from rig.run.motor import motor_fault_states

    assert motor_fault_states(load_rig_config().load_dbc()) == frozenset({4})


def test_the_suspender_list_is_validated_before_any_bus(tmp_path: Path) -> None:
    protocol = _write_protocol(tmp_path, interlocks={**SMALL["interlocks"],
                                                     "suspenders": ["force_torque", "tob"]})
    cli = _cli("run", "tob", "--protocol", str(protocol), "--out", str(tmp_path / "rec"))
    assert cli.returncode == 2
    assert f"{protocol}: interlocks.suspenders[1]: expected one of force_torque" in cli.stderr
    assert not (tmp_path / "rec").exists()


def test_a_suspender_action_from_the_protocol(tmp_path: Path) -> None:
    from rig.commands.run import TobRunOptions, run_tob

    interlocks = {**SMALL["interlocks"], "suspenders": [
        {"name": "force_torque", "action": "abort"}, {"name": "motor_torque", "action": "abort"},
        "stale_devices", "motor_fault"]}
    out = run_tob(TobRunOptions(protocol=str(_write_protocol(tmp_path, interlocks=interlocks)),
                                out=str(tmp_path / "rec"), live=False, keyboard=False,
                                faults=["torque_spike@8"]))
    assert out.status == "aborted" and out.exit_code == 4
    run = read_run(out.recording)
    trip = next(e for e in run.events if e["kind"] == "interlock_tripped")
    assert trip["action"] == "abort"
    assert last_command_is_zero_and_disabled(run) and not violations(run, hold_off_s=2.0)
