"""``rig record --bus socketcan:vcan0``: every frame another node sends, in order, beside candump.

Runs on a real SocketCAN vcan0 (``make test-vcan``: in the QEMU guest of tools/vcan_guest.py).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from rig.recording.reader import open_recording
from tests.socketcan_support import (
    BUS_SPEC,
    SLOWDOWN,
    Candump,
    open_vcan,
    quiet_vcan0,  # noqa: F401  (fixture)
    socketcan_ci_guard,  # noqa: F401  (autouse: a skip fails under CI=true)
)

pytestmark = pytest.mark.socketcan
ROOT = Path(__file__).resolve().parents[1]


def _frames_to_send() -> list[can.Message]:
    frames = [
        can.Message(
            arbitration_id=0x600 + i % 5,
            data=bytes([i % 256, i // 256, 0xAA]),
            is_extended_id=False,
        )
        for i in range(300)
    ]
    frames.insert(100, can.Message(arbitration_id=0x1ABCDE0, data=b"\x01\x02", is_extended_id=True))
    frames.insert(
        200, can.Message(arbitration_id=0x601, is_remote_frame=True, dlc=3, is_extended_id=False)
    )
    return frames


def _key(m: can.Message) -> tuple:
    data = b"" if m.is_remote_frame else bytes(m.data)
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, data)


def test_rig_record_on_vcan0(tmp_path: Path, quiet_vcan0: None) -> None:  # noqa: F811
    out = tmp_path / "vcan.mcap"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), *sys.path]))
    recorder = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "record", "--bus", BUS_SPEC, "--out", str(out)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    sent = _frames_to_send()
    try:
        deadline = time.monotonic() + 30 * SLOWDOWN
        while not out.exists() and time.monotonic() < deadline:  # the bus is open before the file
            time.sleep(0.05)
        assert out.exists(), "rig record did not start"
        time.sleep(0.5 * SLOWDOWN)
        with Candump(tmp_path / "candump.log") as dump, open_vcan() as bus:
            for msg in sent:
                bus.send(msg)
                time.sleep(0.001)
            time.sleep(1.0 * SLOWDOWN)
        captured = [m for m in dump.frames if m.arbitration_id != Candump.MARKER_ID]
    finally:
        recorder.send_signal(signal.SIGINT)  # Ctrl-C finishes the file
        _, err = recorder.communicate(timeout=60 * SLOWDOWN)
    assert recorder.returncode == 130, err
    with open_recording(out) as rec:
        got = [m for m in rec.frames() if m.arbitration_id != Candump.MARKER_ID]
    assert [_key(m) for m in got] == [_key(m) for m in sent]
    # candump -L does not keep a remote frame's dlc: compare it without
    assert [_key(m)[:3] + _key(m)[4:] for m in captured] == [
        _key(m)[:3] + _key(m)[4:] for m in sent
    ]
    # the same kernel receive times as candump's, to the microsecond it prints
    for a, b in zip(got, captured, strict=True):
        assert a.timestamp == pytest.approx(b.timestamp, abs=2e-6)
