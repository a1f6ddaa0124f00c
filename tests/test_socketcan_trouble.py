"""Bus trouble on a real SocketCAN vcan0: error frames, a full transmit queue, a silent node.

The transmit queue is made full the way a stopped CAN controller makes it full: a ``plug``
qdisc on vcan0 holds frames until released; once its small limit is reached the kernel drops
what the host sends and ``send`` fails with errno 105 (ENOBUFS), which the motor driver
retries with a bound. Error frames are sent with python-can and with ``cansend``.
"""

from __future__ import annotations

import errno
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from drivers.errors import SendError
from rig.session.core import Session
from tests.socketcan_support import (
    SLOWDOWN,
    VCAN,
    Candump,
    VcanRig,
    cansend,
    collect,
    open_vcan,
    quiet_vcan0,  # noqa: F401  (fixture)
    require_tool,
    require_vcan0,
    socketcan_ci_guard,  # noqa: F401  (autouse: a skip fails under CI=true)
    vcan_sim,  # noqa: F401  (fixture)
)

pytestmark = pytest.mark.socketcan

CAN_ERR_FLAG = 0x20000000
CAN_ERR_CRTL = 0x00000004  # controller problem; data[1] says which
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_BUSOFF = 0x00000040
MOTOR_CMD_ID = 0x080
#: plug qdisc limit in bytes: 4 classic CAN frames (16 bytes each in the queue)
PLUG_LIMIT_BYTES = 64


@pytest.fixture(autouse=True)
def _vcan0() -> None:
    require_vcan0()


def _tc(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([require_tool("tc"), *args], capture_output=True, text=True,
                          check=False, timeout=30)


@pytest.fixture
def plugged_queue(quiet_vcan0: None) -> Iterator[Any]:  # noqa: F811
    """A ``plug`` qdisc on vcan0 (blocking, 4 frames deep); ``release()`` lets frames go.
    Removed again after the test whatever happens."""
    subprocess.run(["modprobe", "sch_plug"], capture_output=True, check=False, timeout=60)
    added = _tc("qdisc", "add", "dev", VCAN, "root", "plug", "limit", str(PLUG_LIMIT_BYTES))
    if added.returncode != 0:
        pytest.skip(f"cannot add a plug qdisc to {VCAN} (root and sch_plug needed): "
                    f"{added.stderr.strip()}")

    class Plug:
        def block(self) -> None:
            result = _tc("qdisc", "change", "dev", VCAN, "root", "plug", "block")
            assert result.returncode == 0, result.stderr

        def release(self) -> None:
            result = _tc("qdisc", "change", "dev", VCAN, "root", "plug", "release_indefinite")
            assert result.returncode == 0, result.stderr

    plug = Plug()
    plug.block()
    try:
        yield plug
    finally:
        _tc("qdisc", "del", "dev", VCAN, "root")


def _fill(bus: can.BusABC) -> int:
    """Send until the kernel refuses with ENOBUFS; the number of frames that went in."""
    filler = can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False)
    for sent in range(100):
        try:
            bus.send(filler)
        except can.CanOperationError as err:
            assert err.error_code == errno.ENOBUFS, err
            return sent
    raise AssertionError("the plugged transmit queue never filled")


def test_plugged_queue_gives_enobufs_to_a_plain_socket(plugged_queue: Any) -> None:
    with open_vcan() as bus:
        went_in = _fill(bus)
        assert went_in == PLUG_LIMIT_BYTES // 16
        plugged_queue.release()
        bus.send(can.Message(arbitration_id=0x7F0, data=b"\x01", is_extended_id=False))


def test_full_queue_is_retried_with_a_bound_then_reported(plugged_queue: Any) -> None:
    """The motor driver retries a full queue ``send_attempts`` times, then raises SendError;
    the heartbeat task survives the full queue and the command goes out once it drains."""
    with Session(f"socketcan:{VCAN}", control=True) as session, open_vcan() as observer:
        motor = session.motor
        with open_vcan() as filler:
            _fill(filler)
        before = motor.health.send_retries
        with pytest.raises(SendError, match="still full"):
            motor.set_speed_rpm(12.0)
        assert motor.health.send_retries - before >= motor.send_attempts
        time.sleep(0.3)  # the periodic heartbeat meets the full queue too, and keeps going
        assert motor.health.send_retries - before > motor.send_attempts
        assert motor._task is not None

        plugged_queue.release()
        # released during the retry: the back-off is long enough for the release to land
        motor.send_backoff_s = 0.2
        with open_vcan() as filler:
            plugged_queue.block()
            _fill(filler)
        releaser = threading.Timer(0.3, plugged_queue.release)
        releaser.start()
        retries = motor.health.send_retries
        try:
            assert motor.set_speed_rpm(15.0) == 15.0
        finally:
            releaser.join()
        assert motor.health.send_retries > retries
        frames = collect(observer, 1.0 * min(SLOWDOWN, 3))
        commands = [m for m in frames if m.arbitration_id == MOTOR_CMD_ID]
        assert len(commands) >= 3, "the heartbeat did not resume after the queue drained"
        targets = {session.db.decode_message(MOTOR_CMD_ID, m.data, decode_choices=False)
                   ["MotorCmd_TargetSpeed"] for m in commands}
        assert 15.0 in targets


def test_error_frames_are_counted_and_decoding_goes_on(vcan_sim: Any, tmp_path: Path  # noqa: F811
                                                      ) -> None:
    """Error frames (python-can and cansend) amid the simulated rig's traffic: the drivers count
    exactly those, keep decoding every device, candump sees them all, the Notifier survives."""
    with VcanRig(vcan_sim, control=False) as rig, Candump(tmp_path / "errors.log") as dump, \
            open_vcan() as sender:
        rig.sleep(0.2)
        lvdt_before = rig.drivers["lvdt"].health.frames
        for _ in range(10):
            sender.send(can.Message(arbitration_id=CAN_ERR_CRTL, is_error_frame=True,
                                    is_extended_id=False,
                                    data=bytes([0, CAN_ERR_CRTL_RX_WARNING, 0, 0, 0, 0, 0, 0])))
        cansend(f"{CAN_ERR_FLAG | CAN_ERR_BUSOFF:08X}#0000000000000000")
        cansend(f"{CAN_ERR_FLAG | CAN_ERR_CRTL:08X}#0004000000000000")
        rig.sleep(0.3)
        assert rig.notifier is not None and rig.notifier.exception is None
        assert rig.drivers.health.error_frames == 12
        for driver in rig.drivers:
            assert driver.health.decode_errors == 0, driver.name
            assert not driver.is_stale(rig.now()), driver.name
        assert rig.drivers["lvdt"].health.frames > lvdt_before  # still decoding
    errors = [m for m in dump.frames if m.is_error_frame]
    assert len(errors) == 12
    assert sum(1 for m in errors if m.arbitration_id & CAN_ERR_BUSOFF) == 1
    data_ids = {m.arbitration_id for m in dump.frames if not m.is_error_frame}
    assert {0x100, 0x101, 0x130} <= data_ids  # the rig's traffic went on around them


def test_a_node_that_goes_silent_is_stale_then_back(vcan_sim: Any) -> None:  # noqa: F811
    """The LVDT node sends nothing for 0.5 s (its counter runs on): the driver goes stale while
    the others stay fresh, comes back, and counts the frames it missed (100 Hz x 0.5 s)."""
    silent_s = 0.5
    with VcanRig(vcan_sim, control=False) as rig:
        lvdt = rig.drivers["lvdt"]
        rig.sleep(0.3)
        assert not lvdt.is_stale(rig.now())
        lost_before = lvdt.health.lost
        vcan_sim.add_fault(f"silent_node@+0.2:{silent_s}:lvdt")
        deadline = rig.now() + 1.0
        while not lvdt.is_stale(rig.now()) and rig.now() < deadline:
            rig.sleep(0.02)
        assert lvdt.is_stale(rig.now()), "the silent LVDT never went stale"
        for name in ("dynamometer", "top_encoder", "motor"):
            assert not rig.drivers[name].is_stale(rig.now()), name
        rig.sleep(silent_s + 0.3)
        assert not lvdt.is_stale(rig.now()), "the LVDT did not come back"
        assert lvdt.health.stale_events >= 1
        missed = lvdt.health.lost - lost_before
        assert missed == pytest.approx(silent_s * 100, abs=3)
