"""Replaying recordings: back onto a virtual bus (exact frames, order, timing, no actuation),
and to an .rrd file that rerun verifies."""

from __future__ import annotations

import subprocess
import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from rig.cli import main
from rig.recording.reader import RAW_TOPIC, open_recording
from tests.record_helpers import RecordedSession, record_sim

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "recordings" / "sample" / "tob-sample.mcap"
RERUN = ROOT / ".venv" / "bin" / "rerun"
MOTOR_CMD = 0x080


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> RecordedSession:
    return record_sim(tmp_path_factory.mktemp("replay") / "session.mcap", duration_s=2.0)


class _Receiver:
    """A second bus on the same virtual channel, drained in the test's thread."""

    def __init__(self) -> None:
        self.channel = f"replay-test-{uuid.uuid4().hex[:10]}"
        self.bus = can.Bus(interface="virtual", channel=self.channel, ignore_config=True)
        self.frames: list[can.Message] = []

    def drain(self, expected: int, timeout_s: float = 20.0) -> list[can.Message]:
        deadline = time.monotonic() + timeout_s
        while len(self.frames) < expected and time.monotonic() < deadline:
            msg = self.bus.recv(0.2)
            if msg is not None:
                self.frames.append(msg)
        while (msg := self.bus.recv(0.05)) is not None:
            self.frames.append(msg)
        return self.frames

    def close(self) -> None:
        self.bus.shutdown()


@pytest.fixture
def receiver() -> _Receiver:
    r = _Receiver()
    yield r
    r.close()


def _key(m: can.Message) -> tuple:
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data))


def _replay_in_thread(argv: list[str]) -> tuple[list[int], threading.Thread]:
    rc: list[int] = []
    thread = threading.Thread(target=lambda: rc.append(main(argv)))
    thread.start()
    return rc, thread


def test_replay_to_bus_reproduces_frames_exactly(
    recorded: RecordedSession, receiver: _Receiver
) -> None:
    from rig.recording.to_bus import replay_to_bus

    sender = can.Bus(interface="virtual", channel=receiver.channel, ignore_config=True)
    try:
        report = replay_to_bus(recorded.path, sender, speed=float("inf"), allow_actuation=True)
    finally:
        sender.shutdown()
    got = receiver.drain(len(recorded.frames))
    assert report.frames == len(recorded.frames) == len(got)
    assert [_key(m) for m in got] == [_key(m) for m in recorded.frames]


def test_replay_refuses_motor_commands_without_the_flag(
    recorded: RecordedSession, receiver: _Receiver, capsys: pytest.CaptureFixture[str]
) -> None:
    expected = [m for m in recorded.frames if m.arbitration_id != MOTOR_CMD]
    n_cmd = len(recorded.frames) - len(expected)
    assert n_cmd > 0, "the recording should hold the host's motor commands"
    rc, thread = _replay_in_thread(
        ["replay", str(recorded.path), "--to-bus", f"virtual:{receiver.channel}", "--speed", "1000"]
    )
    got = receiver.drain(len(expected))
    thread.join(30)
    assert rc == [0]
    assert not any(m.arbitration_id == MOTOR_CMD for m in got)
    assert [_key(m) for m in got] == [_key(m) for m in expected]
    assert f"refused {n_cmd} actuator frames" in capsys.readouterr().err


def test_replay_keeps_relative_timing(recorded: RecordedSession, receiver: _Receiver) -> None:
    """At speed 2, one second of recording takes half a second, frame gaps scaled alike."""
    from rig.recording.to_bus import replay_to_bus

    sender = can.Bus(interface="virtual", channel=receiver.channel, ignore_config=True)
    try:
        report = replay_to_bus(recorded.path, sender, start_s=0.5, end_s=1.5, speed=2.0)
    finally:
        sender.shutdown()
    got = receiver.drain(report.frames)
    assert len(got) == report.frames > 100
    with open_recording(recorded.path) as rec:
        t0 = rec.time_range_ns()[0] / 1e9
        original = [m for m in rec.frames(t0 + 0.5, t0 + 1.5) if m.arbitration_id != MOTOR_CMD]
    span_original = original[-1].timestamp - original[0].timestamp
    span_replayed = got[-1].timestamp - got[0].timestamp
    assert span_replayed == pytest.approx(span_original / 2.0, rel=0.25)
    mid = len(got) // 2
    assert got[mid].timestamp - got[0].timestamp == pytest.approx(
        (original[mid].timestamp - original[0].timestamp) / 2.0, abs=0.15
    )


def _entities(rrd: Path) -> set[str]:
    out = subprocess.run(
        [str(RERUN), "rrd", "stats", str(rrd)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    lines = out.split("Num chunks per entity", 1)[1].splitlines()
    return {line.split(":")[0].strip() for line in lines if line.startswith("/")}


@pytest.mark.skipif(not RERUN.exists(), reason="the rerun CLI is not in .venv/bin")
def test_replay_rrd_verifies_and_holds_the_entities(
    recorded: RecordedSession, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rrd = tmp_path / "session.rrd"
    assert main(["replay", str(recorded.path), "--rrd", str(rrd)]) == 0
    verify = subprocess.run(
        [str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120
    )
    assert verify.returncode == 0, verify.stderr
    entities = _entities(rrd)
    expected = {
        "/speed/top",
        "/speed/bottom",
        "/speed/command",
        "/load/tob",
        "/load/wob",
        "/spindle/position",
        "/spindle/rop",
        "/orbit/bha",
        "/events",
        "/tob_vs_speed/stack_0",
    }
    assert expected <= entities, expected - entities


def test_replay_of_a_recording_without_our_metadata(
    tmp_path: Path, recorded: RecordedSession
) -> None:
    """Only /can/raw, no metadata, no attachments: info and replay still work."""
    from mcap.writer import Writer

    from rig.recording.reader import (
        RAW_MESSAGE_ENCODING,
        RAW_SCHEMA,
        RAW_SCHEMA_ENCODING,
        RAW_SCHEMA_NAME,
    )

    bare = tmp_path / "bare.mcap"
    with open_recording(recorded.path) as rec, open(bare, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(RAW_SCHEMA_NAME, RAW_SCHEMA_ENCODING, RAW_SCHEMA.encode())
        cid = w.register_channel(RAW_TOPIC, RAW_MESSAGE_ENCODING, sid)
        for log_time, pub, payload in rec.iter_raw(RAW_TOPIC):
            w.add_message(cid, log_time, payload, pub)
        w.finish()
    rrd = tmp_path / "bare.rrd"
    assert main(["replay", str(bare), "--rrd", str(rrd)]) == 0
    assert rrd.stat().st_size > 1000
    assert main(["info", str(bare)]) == 0


def test_the_sample_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    if not SAMPLE.exists():
        pytest.skip("recordings/sample is not built yet")
    assert SAMPLE.stat().st_size <= 2 * 1024 * 1024
    with open_recording(SAMPLE) as rec:
        summary = rec.summary()
        assert summary["frames"] > 0 and summary["channels"]["/results/steps"]["messages"] >= 2
    rrd = tmp_path / "sample.rrd"
    assert main(["replay", str(SAMPLE), "--rrd", str(rrd)]) == 0
    if RERUN.exists():
        assert (
            subprocess.run(
                [str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, timeout=120
            ).returncode
            == 0
        )
