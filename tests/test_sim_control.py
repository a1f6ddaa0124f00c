"""`rig sim` pacing and control: --time-scale, --max-lag, --control stdin (what the vcan tests
drive the separate simulated-rig process with), on virtual buses in this process."""

from __future__ import annotations

import io
import queue
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from rig.cli import main as rig_main
from rig.commands.sim import run_sim
from rig.config.sim import load_plant_config
from sim.errors import ConfigError
from sim.rig import SimulatedRig

PLANT = load_plant_config()

ROOT = Path(__file__).resolve().parents[1]
FRAMES_PER_S = 3870  # every message of the DBC at its cycle time


def _pair() -> tuple[can.BusABC, can.BusABC]:
    channel = f"simctl-{uuid.uuid4().hex[:8]}"
    return (can.Bus(interface="virtual", channel=channel, ignore_config=True),
            can.Bus(interface="virtual", channel=channel, ignore_config=True))


def _drain(bus: can.BusABC) -> list[can.Message]:
    frames = []
    while (msg := bus.recv(0)) is not None:
        frames.append(msg)
    return frames


def test_time_scale_paces_simulated_time_slower_than_the_wall(db: Any, rig_raw: dict[str, Any]) -> None:
    sim_bus, host_bus = _pair()
    try:
        with SimulatedRig(sim_bus, db, rig_raw, PLANT) as rig:
            t0 = time.perf_counter()
            report = rig.run_realtime(duration_s=0.2, time_scale=0.25)
            wall = time.perf_counter() - t0
        assert report.sim_duration_s == pytest.approx(0.2)
        assert report.time_scale == 0.25
        assert 0.78 < wall < 1.6  # 0.2 simulated s at 0.25 simulated s per wall s = 0.8 s
        assert report.frames == round(0.2 * FRAMES_PER_S) == len(_drain(host_bus))
        assert report.slips == 0 and report.p99_lateness_s < 0.1
    finally:
        sim_bus.shutdown()
        host_bus.shutdown()


def test_bad_pacing_arguments_are_refused(db: Any, rig_raw: dict[str, Any]) -> None:
    sim_bus, host_bus = _pair()
    try:
        with SimulatedRig(sim_bus, db, rig_raw, PLANT) as rig:
            for kwargs in ({"time_scale": 0.0}, {"time_scale": float("nan")}, {"max_lag_s": -1.0}):
                with pytest.raises(ConfigError):
                    rig.run_realtime(duration_s=0.01, **kwargs)
            assert rig.frames_sent == 0
    finally:
        sim_bus.shutdown()
        host_bus.shutdown()


def _stall_once(rig: SimulatedRig, at_s: float, stall_s: float, *, paused: bool) -> Any:
    """A ``between`` hook that blocks once for ``stall_s`` when the rig passes ``at_s``."""
    done = [False]

    def between() -> bool:
        if not done[0] and rig.time_s >= at_s:
            done[0] = True
            time.sleep(stall_s)
            return paused
        return False

    return between


@pytest.mark.parametrize("max_lag_s", [None, 0.05])
def test_a_starved_loop_bursts_without_max_lag_and_slips_with_it(
        db: Any, rig_raw: dict[str, Any], max_lag_s: float | None) -> None:
    sim_bus, host_bus = _pair()
    try:
        with SimulatedRig(sim_bus, db, rig_raw, PLANT) as rig:
            between = _stall_once(rig, 0.05, 0.3, paused=False)
            t0 = time.perf_counter()
            report = rig.run_realtime(duration_s=0.2, max_lag_s=max_lag_s, between=between)
            wall = time.perf_counter() - t0
        assert report.sim_duration_s == pytest.approx(0.2)
        if max_lag_s is None:  # the backlog goes out late, in a burst, to catch up
            assert report.slips == 0 and report.max_lateness_s > 0.25
            assert wall < 0.2 + 0.3 + 0.15
        else:  # the schedule moves on by the stall: nothing is sent far behind it
            assert report.slips >= 1 and 0.25 < report.slipped_s < 0.45
            assert report.max_lateness_s < 0.05 + 0.05
            assert wall > 0.2 + 0.25
    finally:
        sim_bus.shutdown()
        host_bus.shutdown()


def test_a_pause_restarts_the_schedule_instead_of_counting_as_late(db: Any, rig_raw: dict[str, Any]) -> None:
    sim_bus, host_bus = _pair()
    try:
        with SimulatedRig(sim_bus, db, rig_raw, PLANT) as rig:
            between = _stall_once(rig, 0.05, 0.3, paused=True)
            report = rig.run_realtime(duration_s=0.2, between=between)
        assert report.slips == 0 and report.max_lateness_s < 0.1
        assert report.wall_s > 0.2 + 0.28
    finally:
        sim_bus.shutdown()
        host_bus.shutdown()


class Operator:
    """Feeds control lines to a `run_sim` in a thread and waits for its acknowledgements."""

    def __init__(self, reply: io.StringIO) -> None:
        self.reply = reply
        self.lines: queue.Queue[str | None] = queue.Queue()

    def __iter__(self) -> Iterator[str]:
        while (line := self.lines.get()) is not None:
            yield line + "\n"

    def say(self, line: str, ack: str, timeout_s: float = 10.0) -> str:
        seen = self.reply.getvalue().count("\n")
        self.lines.put(line)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            new = self.reply.getvalue().splitlines()[seen:]
            for answer in new:
                if answer.startswith(("rig sim: " + ack, "rig sim: control error")):
                    return answer
            time.sleep(0.01)
        raise AssertionError(f"no answer to {line!r}: {self.reply.getvalue()!r}")


def test_control_channel_stack_fault_pause_resume_status_quit() -> None:
    channel = f"simctl-{uuid.uuid4().hex[:8]}"
    listener = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    reply = io.StringIO()
    operator = Operator(reply)
    rigs: list[Any] = []
    result: dict[str, Any] = {}
    runner = threading.Thread(target=lambda: result.update(run_sim(
        f"virtual:{channel}", realtime=True, time_scale=0.5, max_lag_s=0.1, stack=0,
        control=operator, reply=reply, on_started=rigs.append)))
    runner.start()
    try:
        assert operator.say("stack 4", "stack") == "rig sim: stack 4"
        rig = rigs[0]
        assert rig.disk_stack == 4
        answer = operator.say("fault torque_spike@+0.2:0.05", "fault")
        at = float(answer.split("@")[1].split(":")[0])
        assert at == pytest.approx(rig.time_s + 0.2, abs=0.05)  # on the rig's clock
        assert [f.name for f in rig.faults] == ["torque_spike"]
        assert "expected an integer number of disks" in operator.say("stack nine", "stack")
        assert "expected one of" in operator.say("fault nope@1", "fault")
        assert "control error" in operator.say("hover", "x")

        paused_at = float(operator.say("pause", "paused").split()[-2])
        _drain(listener)
        time.sleep(0.3)
        assert _drain(listener) == []  # nothing is sent while paused
        assert rig.time_s == pytest.approx(paused_at, abs=0.002)  # and time stands still
        assert "paused" in operator.say("status", "status")
        assert float(operator.say("resume", "resumed").split()[-2]) == pytest.approx(paused_at, abs=0.002)
        time.sleep(0.3)
        assert len(_drain(listener)) > 0.1 * FRAMES_PER_S * 0.5
        assert operator.say("quit", "quit") == "rig sim: quit"
        runner.join(timeout=10)
        assert not runner.is_alive()
    finally:
        operator.lines.put(None)
        if runner.is_alive():
            operator.lines.put("quit")
            runner.join(timeout=10)
        listener.shutdown()
    assert result["stack"] == 4 and result["time_scale"] == 0.5 and result["mode"] == "realtime"


def test_pacing_flags_are_checked_before_anything_runs(capsys: pytest.CaptureFixture[str]) -> None:
    bus = f"virtual:simctl-{uuid.uuid4().hex[:8]}"
    cases = [
        (["--time-scale", "0.5"], "--time-scale: expected --realtime as well"),
        (["--realtime", "--time-scale", "0"], "--time-scale: expected a number in (0, 10], found 0.0"),
        (["--realtime", "--max-lag", "-1"], "--max-lag: expected a time > 0 in s, found -1.0"),
        (["--max-lag", "0.1"], "--max-lag: expected --realtime as well"),
    ]
    for extra, message in cases:
        assert rig_main(["sim", "--bus", bus, "--duration", "0.1", *extra]) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err


def test_rig_sim_control_on_stdin_as_a_separate_process() -> None:
    """The console path the vcan tests use off the guest: commands piped into `rig sim`."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "sim", "--bus", f"virtual:simctl-{uuid.uuid4().hex[:8]}",
         "--realtime", "--time-scale", "0.5", "--control", "stdin", "--stack", "1"],
        cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None and proc.stdin is not None and proc.stdout is not None
        line = proc.stderr.readline()
        assert "paced at 0.5 simulated s per wall s, stack 1; commands on stdin" in line, line
        proc.stdin.write("stack 3\nstatus\n")
        proc.stdin.flush()
        assert proc.stdout.readline() == "rig sim: stack 3\n"
        assert proc.stdout.readline().startswith("rig sim: status time ")
        proc.stdin.write("quit\n")
        proc.stdin.flush()
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert out.startswith("rig sim: quit\n") and "schedule slipped 0 times" in out
    assert "Traceback" not in err


def test_rig_sim_stops_when_its_control_input_ends() -> None:
    """The process feeding the commands is gone (its end of the pipe closed): no orphan."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "sim", "--bus", f"virtual:simctl-{uuid.uuid4().hex[:8]}",
         "--realtime", "--control", "stdin"],
        cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None and proc.stdin is not None
        assert "commands on stdin" in proc.stderr.readline()
        time.sleep(0.3)
        assert proc.poll() is None  # running while the input is open
        proc.stdin.close()
        proc.wait(timeout=30)
        assert proc.stdout is not None
        out, err = proc.stdout.read(), proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert out.startswith("rig sim: end of input: quit\n") and "rig sim: realtime on" in out
