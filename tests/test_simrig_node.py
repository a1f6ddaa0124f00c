"""SimulatedRig as a node: determinism, time keeping, operator actions, real time, `rig sim`."""

from __future__ import annotations

import threading
import time
import uuid
from typing import Any

import can
import pytest

from rig.cli import main as rig_main
from rig.commands.sim import run_sim
from rig.config.sim import load_plant_config
from sim.errors import ConfigError
from sim.rig import SimulatedRig
from tests.test_simrig_host import SimRigHost

PLANT = load_plant_config()


def _payloads(db: Any, rig_raw: dict[str, Any], seed: int) -> list[tuple[float, int, bytes]]:
    with SimRigHost(db, rig_raw, seed=seed, stack=5, faults=["dropped_frames@0.5:0.3:dynamometer"]) as host:
        host.drive(25.0, 1.5)
        return [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in host.frames]


def test_deterministic_for_a_seed(db: Any, rig_raw: dict[str, Any]) -> None:
    first = _payloads(db, rig_raw, 42)
    assert first == _payloads(db, rig_raw, 42)
    assert first != _payloads(db, rig_raw, 43)


def test_time_is_a_step_count_and_sub_step_remainders_carry(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw) as host:
        rig = host.rig
        for _ in range(1000):
            rig.advance(0.0001)  # shorter than a substep (0.25 ms)
        assert rig.time_s == 0.1  # exactly 400 substeps, not a sum of floats
        for _ in range(7):
            rig.advance(0.0123)
        assert rig.time_s == pytest.approx(0.1 + 7 * 0.0123, abs=0.00025)
        assert rig.time_s / 0.00025 == round(rig.time_s / 0.00025)


def test_set_disk_stack_changes_the_dead_weight(db: Any, rig_raw: dict[str, Any]) -> None:
    with SimRigHost(db, rig_raw) as host:
        assert host.rig.disk_stack == 0
        host.rig.set_disk_stack(6)
        assert host.rig.disk_stack == 6
        assert host.rig.wob_static_N == pytest.approx(850.0 + 6 * 167.5)
        host.run(1.0)
        fz = host.decoded("DYN_FZMZ", 0.5)["Dyn_FzCharge"] / -3.5
        assert fz.mean() == pytest.approx(850.0 + 6 * 167.5, rel=3e-3)
        with pytest.raises(ConfigError, match="n_disks: expected an integer 0..11"):
            host.rig.set_disk_stack(12)
        with pytest.raises(ConfigError):
            host.rig.set_disk_stack(-1)


def test_commands_stamped_on_another_clock_apply_at_once(db: Any, rig_raw: dict[str, Any]) -> None:
    channel = f"simrig-wall-{uuid.uuid4().hex[:8]}"
    sim_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True, preserve_timestamps=True)
    host_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)  # wall-clock stamps
    cmd = db.get_message_by_name("MOTOR_CMD")
    try:
        with SimulatedRig(sim_bus, db, rig_raw, PLANT) as rig:
            for k in range(100):
                data = cmd.encode({"MotorCmd_TargetSpeed": 10.0, "MotorCmd_Enable": 1,
                                   "MotorCmd_QuickStop": 0, "MotorCmd_FaultReset": 0,
                                   "MotorCmd_Accel": 100.0, "MotorCmd_Heartbeat": k % 256})
                host_bus.send(can.Message(arbitration_id=cmd.frame_id, is_extended_id=False, data=data))
                rig.advance(0.02)
            assert rig.commands_received == 100
            assert rig.plant_state().motor_state == "RUNNING"
            assert rig.plant_state().motor_speed_rad_s == pytest.approx(10.0 * 2 * 3.14159265 / 60, rel=1e-3)
    finally:
        sim_bus.shutdown()
        host_bus.shutdown()


def test_close_is_idempotent_and_leaves_the_bus_to_its_owner(db: Any, rig_raw: dict[str, Any]) -> None:
    bus = can.Bus(interface="virtual", channel=f"simrig-close-{uuid.uuid4().hex[:8]}", ignore_config=True)
    try:
        with SimulatedRig(bus, db, rig_raw, PLANT) as rig:
            rig.advance(0.01)
        rig.close()
        with pytest.raises(RuntimeError):
            rig.advance(0.01)
        bus.send(can.Message(arbitration_id=1, is_extended_id=False))  # still open
    finally:
        bus.shutdown()


def test_realtime_paces_to_the_wall_clock_and_reports_lateness(db: Any, rig_raw: dict[str, Any]) -> None:
    channel = f"simrig-rt-{uuid.uuid4().hex[:8]}"
    sim_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    host_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        with SimulatedRig(sim_bus, db, rig_raw, PLANT) as rig:
            t0 = time.perf_counter()
            report = rig.run_realtime(duration_s=0.5)
            wall = time.perf_counter() - t0
            assert report.sim_duration_s == pytest.approx(0.5)
            assert 0.49 < wall < 2.0
            assert report.frames == 1935  # 3870 frames/s
            assert 0.0 <= report.p50_lateness_s <= report.p99_lateness_s <= report.max_lateness_s
            stop = threading.Event()
            threading.Timer(0.2, stop.set).start()
            report = rig.run_realtime(stop_event=stop)
            assert 0.15 < report.sim_duration_s < 1.5
        received = 0
        while host_bus.recv(0) is not None:
            received += 1
        assert received == rig.frames_sent
    finally:
        sim_bus.shutdown()
        host_bus.shutdown()


def test_rig_sim_function_on_a_virtual_bus(db: Any) -> None:
    channel = f"simrig-cmd-{uuid.uuid4().hex[:8]}"
    listener = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        summary = run_sim(f"virtual:{channel}", duration_s=1.0, faults=["silent_node@0.5:0.2:lvdt"],
                          seed=3, stack=2)
        assert summary["mode"] == "accelerated" and summary["sim_s"] == pytest.approx(1.0)
        assert summary["stack"] == 2
        frames = []
        while (msg := listener.recv(0)) is not None:
            frames.append(msg)
        assert len(frames) == summary["frames"] == 3870 - 20 - 2  # 20 LVDT and 2 heartbeats silenced
        assert frames[-1].timestamp == pytest.approx(1.0)  # stamped with simulated time
        summary = run_sim(f"virtual:{channel}", duration_s=0.3, realtime=True)
        assert summary["mode"] == "realtime" and summary["p99_lateness_ms"] >= 0.0
    finally:
        listener.shutdown()


def test_rig_sim_cli(capsys: pytest.CaptureFixture[str]) -> None:
    channel = f"simrig-cli-{uuid.uuid4().hex[:8]}"
    assert rig_main(["sim", "--bus", f"virtual:{channel}", "--duration", "0.1"]) == 0
    assert "387 frames sent" in capsys.readouterr().out  # nobody listening: still sent
    assert rig_main(["sim", "--bus", f"virtual:{channel}", "--duration", "0.1", "--fault", "nope@1"]) == 2
    err = capsys.readouterr().err
    assert "--fault 'nope@1': fault.name: expected one of" in err and "Traceback" not in err
    assert rig_main(["sim", "--bus", "sim", "--duration", "0.1"]) == 2
    assert rig_main(["sim", "--bus", f"virtual:{channel}", "--duration", "0.1", "--stack", "99"]) == 2
    assert rig_main(["sim", "--bus", f"virtual:{channel}", "--duration", "0.2", "--realtime"]) == 0
    assert "p99" in capsys.readouterr().out


def test_frames_do_not_depend_on_how_time_is_chunked(db: Any, rig_raw: dict[str, Any]) -> None:
    runs = []
    for chunk_s, n in ((0.005, 300), (0.0125, 120), (0.5, 3)):
        with SimRigHost(db, rig_raw, seed=9, stack=3) as host:
            host.commanding = False
            host.rig.advance(0.0)
            for _ in range(n):
                host.rig.advance(chunk_s)
                host._drain()
            runs.append([(m.timestamp, m.arbitration_id, bytes(m.data)) for m in host.frames])
    assert runs[0] == runs[1] == runs[2]
    assert len(runs[0]) == 3870 * 1.5


def test_rig_sim_stops_cleanly_on_ctrl_c() -> None:
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "sim", "--bus", f"virtual:ctrlc-{os.getpid()}", "--realtime"],
        cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()  # printed once the node runs and Ctrl-C is handled
        assert "Ctrl-C stops" in line, line
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "rig sim: realtime on virtual:" in out and "p99" in out
    assert "Traceback" not in err


def test_every_receiver_gets_its_own_frames(db: Any, rig_raw: dict[str, Any]) -> None:
    """One receiving bus or two: each receiver owns what it gets (copy semantics kept)."""
    channel = f"simrig-rx-{uuid.uuid4().hex[:8]}"
    sim_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True, preserve_timestamps=True)
    first = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        with SimulatedRig(sim_bus, db, rig_raw, PLANT) as rig:
            rig.advance(0.01)
            alone = [first.recv(0) for _ in range(38)]
            assert all(m is not None for m in alone) and first.recv(0) is None
            second = can.Bus(interface="virtual", channel=channel, ignore_config=True)
            try:
                rig.advance(0.01)
                a = [first.recv(0) for _ in range(38)]
                b = [second.recv(0) for _ in range(38)]
                for x, y in zip(a, b):
                    assert x is not y and x.data is not y.data
                    assert (x.timestamp, x.arbitration_id, bytes(x.data)) == (y.timestamp, y.arbitration_id, bytes(y.data))
                a[0].data[0] ^= 0xFF
                assert a[0].data != b[0].data
            finally:
                second.shutdown()
        # frames of different sends are different objects, with their own payloads
        assert len({id(m) for m in alone}) == 38 and len({id(m.data) for m in alone}) == 38
    finally:
        sim_bus.shutdown()
        first.shutdown()
