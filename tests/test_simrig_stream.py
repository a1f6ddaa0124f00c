"""The simulated rig's frames, exactly: pinned to what a known commit produced, the same on
every path (column hand-over, bus, real time), and never changed once handed over.

The scenario and its record format are in ``tests/simrig_stream.py``. ``PINNED`` is the
SHA-256 of its stream as produced by commit ``PINNED_COMMIT`` (before the accelerated path
packed the frame columns in the kernel); :func:`test_the_pinned_commit_gives_the_pinned_digest`
recomputes it from that commit's sources (``git archive``), so the pin is checked, not trusted.
A change to the frames (ids, timestamps, payloads, their order, what is dropped or late) fails
:func:`test_the_stream_is_the_pinned_one`; if it is intended, re-pin from the new code and say
so in the commit.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from rig.config.sim import load_plant_config
from rig.session.core import AcceleratedVirtualBus
from sim.rig import SimulatedRig
from sim.rig import node as sim_node
from tests.simrig_stream import digest, records

ROOT = Path(__file__).resolve().parents[1]
PINNED_COMMIT = "3d897a68a397ea89f006c0bc802261334c424b1a"
PINNED = "0514d554432bc0b077557d9884f7433ea78bd81d81cf374ad8de097745019754"
PINNED_FRAMES = 15337


def test_the_stream_is_the_pinned_one() -> None:
    stream = records()
    assert sum(len(c) for c in stream[:-1]) // 24 == PINNED_FRAMES
    assert digest(stream) == PINNED


def test_the_column_path_gives_what_the_bus_gives() -> None:
    """Frame by frame and chunk by chunk, in order: the sink's columns (and the fault-mode
    frames that still go over the bus) against every frame sent on the bus."""
    columns, bus = records(columns=True), records(columns=False)
    assert len(columns) == len(bus) == 801
    assert columns == bus


def _git_archive(commit: str, dest: Path) -> bool:
    git = shutil.which("git")
    if git is None or not (ROOT / ".git").exists():
        return False
    known = subprocess.run([git, "-C", str(ROOT), "cat-file", "-e", f"{commit}^{{commit}}"],
                           capture_output=True)
    if known.returncode != 0:
        return False
    archive = subprocess.run([git, "-C", str(ROOT), "archive", commit, "sim", "rig", "drivers",
                              "config"], capture_output=True, check=True).stdout
    dest.mkdir()
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return True


@pytest.mark.slow
def test_the_pinned_commit_gives_the_pinned_digest(tmp_path: Path) -> None:
    """The oracle: the pinned commit's own sim and rig packages run the same scenario (in a
    subprocess; its numba kernel compiles, about 20 s)."""
    old = tmp_path / "pinned"
    if not _git_archive(PINNED_COMMIT, old):
        pytest.skip(f"needs git and commit {PINNED_COMMIT[:10]} (a source checkout)")
    out = subprocess.run([sys.executable, str(ROOT / "tests" / "simrig_stream.py"), str(old)],
                         capture_output=True, text=True, cwd=tmp_path, timeout=900)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [PINNED, str(PINNED_FRAMES)]


def test_handed_over_columns_are_never_written_again(db: Any, rig_raw: dict[str, Any]) -> None:
    """The sink gets slices of a column block; later chunks (and fresh blocks) leave them be."""
    channel = f"simrig-cols-{uuid.uuid4().hex[:8]}"
    bus = AcceleratedVirtualBus(channel)
    try:
        rig = SimulatedRig(bus, db, rig_raw, load_plant_config(), seed=4)
        kept: list[tuple[Any, ...]] = []
        rig.column_sink = kept.append
        seconds = 1.5 * sim_node.COLUMN_BLOCK_ROWS / 3870  # into a second block
        for _ in range(round(seconds / 0.005)):
            rig.advance(0.005)
            kept[-1] = (kept[-1], tuple(np.array(c, copy=True) for c in kept[-1]))
        assert sum(len(cols[0]) for cols, _ in kept) > 1.2 * sim_node.COLUMN_BLOCK_ROWS
        for cols, copies in kept:
            assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(cols, copies))
        t = np.concatenate([cols[0] for cols, _ in kept])
        assert np.all(np.diff(t) >= 0) and t[-1] == pytest.approx(seconds, abs=0.001)
        rig.close()
    finally:
        bus.shutdown()


def test_real_time_sends_the_frames_accelerated_mode_sends(db: Any, rig_raw: dict[str, Any]) -> None:
    """Same seed, no commands: the same ids and payloads, stamped at the same sample times
    (on the wall clock's epoch)."""
    def run(realtime: bool) -> tuple[list[tuple[int, bytes]], np.ndarray, float]:
        channel = f"simrig-rtacc-{uuid.uuid4().hex[:8]}"
        sim_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True,
                          preserve_timestamps=True)
        host = can.Bus(interface="virtual", channel=channel, ignore_config=True,
                       preserve_timestamps=True)
        try:
            rig = SimulatedRig(sim_bus, db, rig_raw, load_plant_config(), seed=8)
            rig.set_disk_stack(3)
            epoch = 0.0
            if realtime:
                epoch = time.time()
                rig.run_realtime(duration_s=0.2)
            else:
                for _ in range(40):
                    rig.advance(0.005)
            frames = []
            while (msg := host.recv(0)) is not None:
                frames.append(msg)
            rig.close()
        finally:
            sim_bus.shutdown()
            host.shutdown()
        return ([(m.arbitration_id, bytes(m.data)) for m in frames],
                np.array([m.timestamp for m in frames]), epoch)

    acc, t_acc, _ = run(False)
    rt, t_rt, epoch = run(True)
    assert len(acc) == 774 and rt == acc
    assert np.all(np.abs((t_rt - t_rt[0]) - (t_acc - t_acc[0])) < 1e-6)
    assert abs(t_rt[0] - t_acc[0] - epoch) < 0.5


def test_the_motor_command_payload_is_the_codecs(rig_config: Any) -> None:
    """The motor driver encodes a command once and puts each heartbeat in: the same bytes as
    encoding every frame."""
    from dataclasses import replace

    from drivers import DriverSet
    from drivers.motor import MotorCommand

    channel = f"simrig-cmd-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        drivers = DriverSet.from_config(bus, rig_config.load_dbc(), rig_config.raw)
        motor = drivers.motor
        assert motor._heartbeat_bits is not None  # the DBC's heartbeat: 8 bits at 56
        base = MotorCommand(target_speed_rpm=12.35, enable=True, accel_rpm_per_s=60.0)
        for command in (base, replace(base, quick_stop=True, target_speed_rpm=0.0),
                        replace(base, fault_reset=True, enable=False), MotorCommand()):
            for heartbeat in range(256):
                assert motor._payload(command, heartbeat) == motor.encode_command(command,
                                                                                  heartbeat)
        drivers.close()
    finally:
        bus.shutdown()


def test_the_accelerated_bus_hands_each_receiver_its_own_copy() -> None:
    channel = f"simrig-copy-{uuid.uuid4().hex[:8]}"
    sender, receiver = AcceleratedVirtualBus(channel), AcceleratedVirtualBus(channel)
    try:
        sent = [can.Message(timestamp=1.25, arbitration_id=0x80, is_extended_id=False,
                            data=bytes(range(8))),
                can.Message(timestamp=2.5, arbitration_id=0x1234567, is_extended_id=True,
                            data=b"\x01\x02", channel="x"),
                can.Message(timestamp=3.0, arbitration_id=0x81, is_extended_id=False,
                            is_remote_frame=True, dlc=4)]
        for msg in sent:
            sender.send(msg)
        got = [receiver.recv(0) for _ in sent]
        assert receiver.recv(0) is None
        for msg, rx in zip(sent, got):
            assert rx is not None and rx is not msg and rx.data is not msg.data
            assert rx.equals(msg, timestamp_delta=0.0, check_channel=False, check_direction=False)
            assert rx.is_rx and rx.channel == channel
        sent[0].data[0] = 0xFF  # the sender's later edits are not the receiver's
        assert got[0] is not None and got[0].data[0] == 0
    finally:
        sender.shutdown()
        receiver.shutdown()


def test_chunks_that_do_not_start_on_a_tick_give_the_same_frames(db: Any,
                                                                 rig_raw: dict[str, Any]) -> None:
    """The frames do not depend on how ``advance`` cuts time: 1 ms steps, against a first
    step of one substep (half a tick) and then 10 ms chunks that never start on a tick (each one
    the kernel's largest, and a single call of it)."""
    streams = []
    calls = []
    for steps in ([0.001] * 1500, [0.0005] + [0.01] * 149 + [0.0095]):
        channel = f"simrig-cut-{uuid.uuid4().hex[:8]}"
        bus = AcceleratedVirtualBus(channel)
        try:
            rig = SimulatedRig(bus, db, rig_raw, load_plant_config(), seed=9)
            rig.set_disk_stack(3)
            kept: list[tuple[Any, ...]] = []
            rig.column_sink = kept.append
            run = rig._run
            count = [0]

            def counted(*args: Any, run: Any = run, count: list[int] = count) -> Any:
                count[0] += 1
                return run(*args)

            rig._run = counted  # type: ignore[method-assign]
            for dt in steps:
                rig.advance(dt)
            rig.close()
            calls.append(count[0])
            streams.append([np.concatenate(c) for c in zip(*kept)])
        finally:
            bus.shutdown()
    for a, b in zip(*streams):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert len(streams[0][0]) > 5000
    assert calls[1] <= 152  # one kernel call per chunk (before: two after the odd first step)
