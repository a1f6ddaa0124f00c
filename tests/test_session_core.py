"""Sessions and clocks: accelerated chunks and hooks, listeners, closing, real time on a bus."""

from __future__ import annotations

import threading
import time
import uuid

import can
import can.interfaces.virtual as can_virtual
import pytest

from rig.errors import BusError, RigError
from rig.session.clock import AcceleratedClock
from rig.session.core import Session
from tests.conftest import FakeRig
from tests.test_drivers_suite import _simulated_rig_available


def fake_session(rig_config, **kw) -> Session:
    return Session("sim", config=rig_config, rig_factory=lambda *a: FakeRig(*a), **kw)


def test_accelerated_sleep_advances_in_chunks_with_hooks(rig_config):
    with fake_session(rig_config) as s:
        assert s.mode == "accelerated" and s.now() == 0.0
        ticks = []
        remove = s.on_tick(ticks.append)
        s.sleep(0.1)  # in chunks of ACCELERATED_CHUNK_S (10 ms)
        assert ticks == pytest.approx([0.010 * k for k in range(1, 11)], abs=1e-12)
        s.sleep(0.0123)  # not a multiple of the chunk
        assert s.now() == pytest.approx(0.1123, abs=1e-12)
        assert ticks[-2:] == pytest.approx([0.11, 0.1123], abs=1e-12) and len(ticks) == 12
        remove()
        s.sleep(0.05)
        assert len(ticks) == 12
        for bad in (-1.0, float("nan"), float("inf")):
            with pytest.raises(ValueError):
                s.sleep(bad)
        # frames are in the listeners when sleep returns, stamped with sim time
        assert s.drivers.dynamometer.latest.t_s == pytest.approx(s.now(), abs=1e-3)
        assert s.sim.time_s == pytest.approx(s.now(), abs=1e-3)  # FakeRig ticks at 1 ms


def test_a_tick_hook_that_raises_stops_the_sleep(rig_config):
    with fake_session(rig_config) as s:
        def interlock(now_s: float) -> None:
            if now_s >= 0.02:
                raise RigError("tripped")

        s.on_tick(interlock)
        with pytest.raises(RigError, match="tripped"):
            s.sleep(1.0)
        assert s.now() == pytest.approx(0.02)


def test_chunk_size_is_bounded():
    """The interlocks see every sample at most one chunk late: no chunk beyond 10 ms."""
    for bad in (0.0101, 0.02, 0.0, -0.005):
        with pytest.raises(ValueError):
            AcceleratedClock(FakeSimClock(), None, [], chunk_s=bad)
    assert AcceleratedClock(FakeSimClock(), None, [], chunk_s=0.005)._chunk_ns == 5_000_000


class FakeSimClock:
    time_s = 0.0

    def advance(self, dt_s: float) -> None:
        self.time_s += dt_s


def test_extra_listener_gets_received_and_sent_frames(rig_config):
    with fake_session(rig_config) as s:
        reader = can.BufferedReader()
        s.add_listener(reader)
        s.sleep(0.2)
        frames = []
        while (m := reader.get_message(0)) is not None:
            frames.append(m)
        ids = [m.arbitration_id for m in frames]
        assert ids.count(0x101) == 200  # DYN_FZMZ at 1 kHz
        assert ids.count(0x080) == 10  # our MOTOR_CMD at 50 Hz, stamped with sim time
        cmd_times = [m.timestamp for m in frames if m.arbitration_id == 0x080]
        assert cmd_times == pytest.approx([0.02 * k for k in range(10)])
        s.remove_listener(reader)
        s.sleep(0.05)
        assert reader.get_message(0) is None


def test_listener_errors_go_to_its_on_error(rig_config):
    class Flaky(can.Listener):
        def __init__(self) -> None:
            self.errors = 0

        def on_message_received(self, msg: can.Message) -> None:
            raise ValueError("flaky")

        def on_error(self, exc: Exception) -> None:
            self.errors += 1

    class Fatal(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            raise ValueError("disk full")

    with fake_session(rig_config) as s:
        flaky = Flaky()
        s.add_listener(flaky, include_sent=False)
        s.sleep(0.01)
        assert flaky.errors > 0
        s.remove_listener(flaky)
        s.add_listener(Fatal(), include_sent=False)
        with pytest.raises(NotImplementedError):  # can.Listener.on_error: not handled
            s.sleep(0.01)


def test_close_is_idempotent_stops_listeners_and_zeroes_the_motor(rig_config):
    s = fake_session(rig_config)
    reader = can.BufferedReader()
    s.add_listener(reader)
    s.motor.enable()
    s.motor.set_speed_rpm(50.0)
    s.sleep(0.1)
    channel = s.channel
    assert channel in can_virtual.channels
    s.close()
    s.close()
    assert s.closed and channel not in can_virtual.channels
    sent = []
    while (m := reader.get_message(0)) is not None:
        if m.arbitration_id == 0x080:
            sent.append(m)
    last = s.db.decode_message("MOTOR_CMD", sent[-1].data)
    assert last["MotorCmd_TargetSpeed"] == 0 and last["MotorCmd_Enable"] == 0
    assert reader.is_stopped  # stopped on close, like can.Notifier does
    with pytest.raises(RigError):
        s.sleep(0.1)


def test_failing_rig_factory_leaves_nothing_open(rig_config):
    def broken(*args):
        raise RuntimeError("plant exploded")

    before = set(can_virtual.channels)
    with pytest.raises(RuntimeError, match="exploded"):
        Session("sim", config=rig_config, rig_factory=broken)
    assert set(can_virtual.channels) == before


def test_bad_bus_spec_is_one_line(rig_config):
    with pytest.raises(BusError) as info:
        Session("socketcan:vcan0", config=rig_config)
    assert "socketcan:vcan0" in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(BusError, match="INTERFACE:CHANNEL"):
        Session("vcan0", config=rig_config)


def test_disk_stack_only_on_the_simulated_rig(rig_config):
    with Session(f"virtual:{uuid.uuid4().hex}", config=rig_config, control=False) as s:
        with pytest.raises(RigError, match="operator"):
            s.set_disk_stack(2)


def test_sessions_are_deterministic(rig_config):
    def run() -> list[tuple[float, float]]:
        with fake_session(rig_config) as s:
            got = []
            s.drivers.top_encoder.subscribe(lambda x: got.append((x.t_s, x.angle_rad)))
            s.motor.enable()
            s.motor.set_speed_rpm(25.0)
            s.sleep(0.5)
            return got

    assert run() == run()


def test_realtime_session_with_a_rig_in_another_thread(rig_config):
    """Real time: Notifier, send_periodic heartbeat, WallClock; a FakeRig paced by a thread."""
    channel = f"rt-{uuid.uuid4().hex}"
    sim_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        fake = FakeRig(sim_bus, rig_config.load_dbc(), rig_config.raw)
        stop = threading.Event()

        def pace() -> None:
            start = time.monotonic()
            while not stop.is_set():
                behind = time.monotonic() - start - fake.time_s
                if behind >= 0.005:
                    fake.advance(0.005)
                else:
                    time.sleep(0.001)

        thread = threading.Thread(target=pace, daemon=True)
        thread.start()
        try:
            with Session(f"virtual:{channel}", config=rig_config) as s:
                assert s.mode == "realtime"
                ticks = []
                s.on_tick(ticks.append)
                s.motor.enable()
                s.motor.set_speed_rpm(30.0)
                s.sleep(0.6)
                assert s.notifier.exception is None
                assert len(ticks) >= 20  # <= 5 ms chunks (fewer on a loaded machine)
                dyn = s.drivers.dynamometer
                assert dyn.health.frames > 150
                fresh = False
                for _ in range(100):  # fresh at some point (jitter of a loaded machine)
                    if not dyn.is_stale(s.now()):
                        fresh = True
                        break
                    s.sleep(0.01)
                assert fresh
                assert fake.commands_received >= 10  # ~50 Hz heartbeat reached the drive
                assert fake.target_rpm == 30.0 and fake.enabled
        finally:
            stop.set()
            thread.join(2.0)
        fake.advance(0.001)  # the drive reads the session's last command
        assert fake.target_rpm == 0.0 and not fake.enabled
    finally:
        sim_bus.shutdown()


@pytest.mark.skipif(not _simulated_rig_available(), reason="sim.rig.SimulatedRig not there yet")
def test_realtime_simulated_rig_in_a_thread(rig_config):
    before = set(can_virtual.channels)
    with Session("sim", config=rig_config, realtime=True, seed=2) as s:
        assert s.mode == "realtime" and s.notifier is not None
        s.motor.enable()
        s.motor.set_speed_rpm(20.0)
        s.sleep(0.8)
        dyn = s.drivers.dynamometer
        assert dyn.health.frames > 300 and dyn.latest is not None
        assert abs(dyn.latest.rx_time_s - time.time()) < 0.5  # stamped on the wall clock
        assert s.motor.latest.speed_rpm > 5.0  # the heartbeat and commands reach the drive
        thread = s._sim_thread
    assert not thread.is_alive() and s.sim_error is None
    assert set(can_virtual.channels) == before


def test_quick_stop_in_accelerated_mode_carries_the_time_it_was_sent(rig_config):
    with fake_session(rig_config) as s:
        reader = can.BufferedReader()
        s.add_listener(reader)
        s.motor.enable()
        s.motor.set_speed_rpm(30.0)

        def trip(now_s: float) -> None:
            if now_s >= 0.0375 and not s.motor.command.quick_stop:
                s.motor.quick_stop()

        s.on_tick(trip)
        s.sleep(0.06)
        stops = []
        while (m := reader.get_message(0)) is not None:
            if m.arbitration_id == 0x080 and m.data[2] & 0x02:
                stops.append(m.timestamp)
        assert stops[0] == pytest.approx(0.04)  # the tick at 40 ms sent it at once
        assert s.sim.quick_stopped
