"""Each driver on frames encoded by cantools: calibration, sample times, health, motor commands."""

from __future__ import annotations

import errno
import math
import time
import uuid
from typing import Any

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import (
    DriverSet,
    DynamometerDriver,
    EddyProbeDriver,
    LoadCellDriver,
    LvdtDriver,
    MotorDriver,
    SampleClock,
    TopEncoderDriver,
    device_config,
)
from drivers.errors import DriverError, LimitError, SendError


def frame(db: Any, name: str, values: dict[str, float], t: float, **kw: Any) -> can.Message:
    message = db.get_message_by_name(name)
    full = {s.name: 0 for s in message.signals}
    full.update(values)
    return can.Message(arbitration_id=message.frame_id, is_extended_id=False,
                       data=message.encode(full, strict=True), timestamp=t, **kw)


def dyn_pair(db, k, fz_pC=-3500.0, mz_pC=-1600.0, fx_pC=77.5, fy_pC=-40.0, t0=100.0, sat=0,
             status=0):
    t = t0 + k * 0.001
    return (frame(db, "DYN_FXY", {"Dyn_FxCharge": fx_pC, "Dyn_FyCharge": fy_pC,
                                  "Dyn_Fxy_Counter": k % 256}, t),
            frame(db, "DYN_FZMZ", {"Dyn_FzCharge": fz_pC, "Dyn_MzCharge": mz_pC,
                                   "Dyn_FzMzSat": sat, "Dyn_FzMz_Status": status,
                                   "Dyn_FzMz_Counter": k % 256}, t))


@pytest.fixture
def dyno(db, rig_raw):
    with DynamometerDriver(None, db, device_config(rig_raw, "dynamometer")) as driver:
        yield driver


def test_dynamometer_calibration_and_pairing(dyno, db, rig_raw):
    cal = rig_raw["calibration"]["dynamometer"]
    samples = []
    dyno.subscribe(samples.append)
    fxy, fzmz = dyn_pair(db, 0, fz_pC=-4000.0, mz_pC=-2400.0, fx_pC=-780.0, fy_pC=390.0)
    dyno.on_message_received(fxy)
    assert samples == []  # published on DYN_FZMZ
    dyno.on_message_received(fzmz)
    (s,) = samples
    assert s.fz_N == pytest.approx(-4000.0 / cal["fz_pC_per_N"])
    assert s.mz_Nm == pytest.approx(-2400.0 / cal["mz_pC_per_Nm"])
    assert s.fx_N == pytest.approx(-780.0 / cal["fx_pC_per_N"])
    assert s.fy_N == pytest.approx(390.0 / cal["fy_pC_per_N"])
    assert (s.t_s, s.rx_time_s, s.counter, s.saturated) == (100.0, 100.0, 0, False)
    assert dyno.latest is s
    # DYN_FZMZ without its DYN_FXY: lateral forces unknown
    _, fzmz = dyn_pair(db, 1)
    dyno.on_message_received(fzmz)
    assert math.isnan(samples[-1].fx_N) and math.isnan(samples[-1].fy_N)
    assert dyno.health.lost == 0 and dyno.health.frames == 3
    for msg in dyn_pair(db, 2):  # the missing DYN_FXY 1 shows as a gap now
        dyno.on_message_received(msg)
    assert dyno.health.lost == 1 and samples[-1].fx_N == pytest.approx(77.5 / cal["fx_pC_per_N"])


def test_counter_unwrap_gives_exact_sample_times(dyno, db):
    times = []
    dyno.subscribe(lambda s: times.append(s.t_s))
    for k in range(700):  # 2.7 counter wraps
        for msg in dyn_pair(db, k):
            dyno.on_message_received(msg)
    assert times == [100.0 + k * 0.001 for k in range(700)]
    assert dyno.health.lost == 0 and dyno.health.frames == 1400


def test_gaps_count_lost_frames_and_keep_the_time_base(dyno, db):
    times = []
    dyno.subscribe(lambda s: times.append(s.t_s))
    kept = [k for k in range(400) if k not in (10, 11, 12, 300)]
    for k in kept:
        for msg in dyn_pair(db, k):
            dyno.on_message_received(msg)
    assert dyno.health.lost == 2 * 4  # both frames of 4 samples
    assert times == pytest.approx([100.0 + k * 0.001 for k in kept], abs=1e-12)


def test_silence_longer_than_a_counter_wrap_uses_receive_times(dyno, db):
    times = []
    dyno.subscribe(lambda s: times.append(s.t_s))
    for k in list(range(5)) + list(range(1005, 1010)):  # 1000 samples (3.9 wraps) missing
        for msg in dyn_pair(db, k):
            dyno.on_message_received(msg)
    assert dyno.health.lost == 2 * 1000
    assert times[5] == pytest.approx(100.0 + 1005 * 0.001)


def test_repeated_and_late_counters_are_not_published(dyno, db):
    seen = []
    dyno.subscribe(seen.append)
    for k in range(5):
        for msg in dyn_pair(db, k):
            dyno.on_message_received(msg)
    for msg in dyn_pair(db, 4):  # repeated
        dyno.on_message_received(msg)
    for msg in dyn_pair(db, 2, t0=100.0 + 0.003):  # an old frame, late
        dyno.on_message_received(msg)
    assert len(seen) == 5
    assert dyno.health.duplicates == 4 and dyno.health.lost == 0
    assert dyno.health.frames == 14


def test_saturation_and_out_of_range(dyno, db, rig_raw):
    for msg in dyn_pair(db, 0, sat=2):
        dyno.on_message_received(msg)
    assert dyno.latest.saturated and dyno.health.saturated == 1
    for msg in dyn_pair(db, 1, status=3):  # status SATURATED
        dyno.on_message_received(msg)
    assert dyno.latest.saturated and dyno.health.saturated == 2
    for msg in dyn_pair(db, 2, fz_pC=-81000.0):  # at the amplifier range
        dyno.on_message_received(msg)
    assert dyno.health.saturated == 3
    assert dyno.health.out_of_range == 1  # Fz = 23 kN > limits.wob_N.max
    for msg in dyn_pair(db, 3, status=9):  # undefined status
        dyno.on_message_received(msg)
    assert dyno.health.out_of_range == 2
    assert dyno.health.status_not_ok == 2


def test_frames_that_are_not_data(dyno, db):
    good = dyn_pair(db, 0)[1]
    dyno.on_message_received(can.Message(arbitration_id=0x101, is_extended_id=False,
                                         data=good.data[:7], timestamp=1.0))
    dyno.on_message_received(can.Message(arbitration_id=0x101, is_extended_id=True,
                                         data=good.data, timestamp=1.0))
    dyno.on_message_received(can.Message(arbitration_id=0x101, is_remote_frame=True, dlc=8,
                                         is_extended_id=False))
    dyno.on_message_received(can.Message(is_error_frame=True, timestamp=1.0))
    dyno.on_message_received(can.Message(arbitration_id=0x555, is_extended_id=False, data=b"x"))
    dyno.on_message_received(frame(db, "HB_DYNO", {"Dyn_HbState": 5, "Dyn_HbCounter": 1}, 1.0))
    dyno.on_message_received("not a frame")  # type: ignore[arg-type]
    h = dyno.health
    assert (h.wrong_length, h.unknown, h.remote_frames, h.error_frames, h.heartbeats,
            h.decode_errors, h.frames) == (1, 2, 1, 1, 1, 1, 0)
    assert h.received == 7
    assert dyno.node_state == 5
    dyno.on_error(OSError("bus gone"))
    assert h.listener_errors == 1


def test_stale_after_k_periods(dyno, db, rig_raw):
    k = rig_raw["stale_periods"]
    assert dyno.is_stale(0.0) and dyno.health.stale
    for msg in dyn_pair(db, 0):
        dyno.on_message_received(msg)
    timeout = max(k * 0.001, dyno.stale_min_s)
    assert dyno.stale_timeout_s == timeout
    assert not dyno.is_stale(100.0 + timeout - 1e-6)
    assert dyno.is_stale(100.0 + timeout + 1e-6)
    assert dyno.health.stale_events == 1


def test_subscriber_errors_are_counted_not_raised(dyno, db):
    def broken(sample):
        raise RuntimeError("boom")

    got = []
    unsubscribe = dyno.subscribe(broken)
    dyno.subscribe(got.append)
    for msg in dyn_pair(db, 0):
        dyno.on_message_received(msg)
    assert dyno.health.subscriber_errors == 1 and len(got) == 1
    unsubscribe()
    for msg in dyn_pair(db, 1):
        dyno.on_message_received(msg)
    assert dyno.health.subscriber_errors == 1 and len(got) == 2


def test_encoder_unwraps_counts_over_many_revolutions(db, rig_raw):
    cpr = rig_raw["calibration"]["top_encoder"]["counts_per_rev"]
    enc = TopEncoderDriver(None, db, device_config(rig_raw, "top_encoder"))
    step = 7919  # counts per frame: the 16-bit count wraps every ~8 frames
    for k in range(100):
        enc.on_message_received(frame(db, "ENC_TOP", {
            "EncTop_Count": (1000 + k * step) % 65536, "EncTop_Speed": 12.5,
            "EncTop_Counter": k % 256}, 5.0 + k * 0.002))
    s = enc.latest
    assert s.angle_rad == pytest.approx(99 * step * 2 * math.pi / cpr)
    assert s.speed_rad_s == pytest.approx(12.5, abs=1e-4)
    assert s.speed_rpm == pytest.approx(12.5 * 60 / (2 * math.pi), abs=1e-3)
    assert s.t_s == pytest.approx(5.0 + 99 * 0.002)
    # backwards rotation through the wrap
    enc2 = TopEncoderDriver(None, db, device_config(rig_raw, "top_encoder"))
    for k, count in enumerate([5, 65530, 65000]):
        enc2.on_message_received(frame(db, "ENC_TOP", {"EncTop_Count": count,
                                                       "EncTop_Counter": k}, k * 0.002))
    assert enc2.latest.angle_rad == pytest.approx(-(5 + 536) * 2 * math.pi / cpr)


def test_lvdt_eddy_loadcell_calibration(db, rig_raw):
    cal = rig_raw["calibration"]
    lvdt = LvdtDriver(None, db, device_config(rig_raw, "lvdt"))
    lvdt.on_message_received(frame(db, "LVDT", {"Lvdt_Voltage": 4.5}, 1.0))
    assert lvdt.latest.position_m == pytest.approx(cal["lvdt"]["gain_m_per_V"] * 4.5
                                                   + cal["lvdt"]["offset_m"])
    assert lvdt.health.out_of_range == 0
    lvdt.on_message_received(frame(db, "LVDT", {"Lvdt_Voltage": 16.0, "Lvdt_Counter": 1}, 1.01))
    assert lvdt.health.out_of_range == 1  # 0.352 m is beyond the 0.22 m travel

    eddy = EddyProbeDriver(None, db, device_config(rig_raw, "eddy_probes"))
    eddy.on_message_received(frame(db, "EDDY_XY", {"Eddy_XVoltage": 3.0,
                                                   "Eddy_YVoltage": -2.5}, 1.0))
    e = cal["eddy_probes"]
    assert eddy.latest.x_m == pytest.approx(e["x_gain_m_per_V"] * 3.0 + e["x_offset_m"])
    assert eddy.latest.y_m == pytest.approx(e["y_gain_m_per_V"] * -2.5 + e["y_offset_m"])

    load = LoadCellDriver(None, db, device_config(rig_raw, "load_cell"))
    load.on_message_received(frame(db, "LOADCELL", {"Load_Signal": -1.2345}, 1.0))
    c = cal["load_cell"]
    assert load.latest.force_N == pytest.approx(c["gain_N_per_mV"] * -1.2345 + c["offset_N"])


def test_missing_calibration_is_a_driver_error(db, rig_raw):
    config = device_config(rig_raw, "lvdt")
    del config["calibration"]["gain_m_per_V"]
    with pytest.raises(DriverError, match="gain_m_per_V"):
        LvdtDriver(None, db, config)


def test_driverset_dispatch_and_accounting(db, rig_raw):
    drivers = DriverSet.from_config(None, db, rig_raw)
    msgs = list(dyn_pair(db, 0)) + [
        frame(db, "ENC_BOT", {"EncBot_Speed": 1.0}, 100.0),
        frame(db, "HB_LVDT", {"Lvdt_HbState": 5}, 100.0),
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""),
        can.Message(is_error_frame=True),
    ]
    for msg in msgs:
        drivers.on_message_received(msg)
    assert drivers["dynamometer"].health.frames == 2
    assert drivers.bottom_encoder.health.frames == 1
    assert drivers.lvdt.health.heartbeats == 1
    assert drivers.health.unknown == 1 and drivers.health.error_frames == 1
    assert drivers.accounted() == drivers.health.received == len(msgs)
    report = drivers.report(now_s=100.0)
    assert report["devices"]["dynamometer"]["frames"] == 2
    assert report["devices"]["motor"]["stale"] is True
    drivers.close()
    drivers.close()


# ----- motor -------------------------------------------------------------------------------
class FakeFullBus(can.BusABC):
    """A bus whose transmit queue is full for the first ``full_for`` sends."""

    def __init__(self, full_for: int, error: Exception | None = None) -> None:
        super().__init__(channel="fake")
        self.full_for = full_for
        self.error = error
        self.sent: list[can.Message] = []
        self.attempts = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.attempts += 1
        if self.error is not None:
            raise self.error
        if self.attempts <= self.full_for:
            raise can.CanOperationError("Failed to transmit: No buffer space available",
                                        errno.ENOBUFS)
        self.sent.append(msg)

    def _recv_internal(self, timeout):  # pragma: no cover - never received from
        return None, False


@pytest.fixture
def motor_config(rig_raw):
    return device_config(rig_raw, "motor")


def decode_cmd(db, msg):
    return db.decode_message("MOTOR_CMD", msg.data, decode_choices=False)


def test_speed_policy(db, motor_config):
    motor = MotorDriver(None, db, motor_config)
    assert motor.clamp_speed_rpm(0) == 0.0
    assert motor.clamp_speed_rpm(0.1) == 0.5  # below the minimum: the minimum
    assert motor.clamp_speed_rpm(30.0) == 30.0
    assert motor.clamp_speed_rpm(5000.0) == 1370.0
    for bad in (-1.0, math.nan, math.inf, "10", True):
        with pytest.raises(LimitError):
            motor.clamp_speed_rpm(bad)  # type: ignore[arg-type]
    assert motor.clamp_acceleration_rpm_per_s(1e6) == 120.0
    with pytest.raises(LimitError):
        motor.clamp_acceleration_rpm_per_s(0.0)


def test_limits_are_checked_before_anything_is_sent(db, motor_config):
    bus = FakeFullBus(0)
    motor = MotorDriver(bus, db, motor_config)
    motor.poll(0.0)
    assert len(bus.sent) == 1
    with pytest.raises(LimitError):
        motor.set_speed_rpm(math.nan)
    with pytest.raises(LimitError):
        motor.set_speed_rpm(-20.0)
    motor.poll(0.005)
    assert len(bus.sent) == 1  # nothing changed, nothing due
    assert motor.command.target_speed_rpm == 0.0
    motor.close()


def test_accelerated_poll_schedule_heartbeat_and_commands(db, motor_config):
    bus = FakeFullBus(0)
    motor = MotorDriver(bus, db, motor_config)
    for i in range(41):  # 200 ms of 5 ms chunks
        motor.poll(i * 0.005)
    assert [m.timestamp for m in bus.sent] == pytest.approx([0.02 * n for n in range(11)])
    beats = [decode_cmd(db, m)["MotorCmd_Heartbeat"] for m in bus.sent]
    assert beats == list(range(1, 12))
    motor.enable()
    assert motor.set_speed_rpm(3000.0) == 1370.0
    motor.poll(0.205)  # changed: sent at once, not at the next period
    cmd = decode_cmd(db, bus.sent[-1])
    assert cmd["MotorCmd_Enable"] == 1 and cmd["MotorCmd_TargetSpeed"] == 1370.0
    assert cmd["MotorCmd_Accel"] == pytest.approx(120.0)
    motor.reset_fault()
    motor.poll(0.21)
    motor.poll(0.22)
    resets = [decode_cmd(db, m)["MotorCmd_FaultReset"] for m in bus.sent[-2:]]
    assert resets == [1, 0]  # one rising edge
    motor.close()
    last = decode_cmd(db, bus.sent[-1])
    assert (last["MotorCmd_TargetSpeed"], last["MotorCmd_Enable"]) == (0.0, 0)
    n = len(bus.sent)
    motor.close()
    assert len(bus.sent) == n
    with pytest.raises(DriverError):
        motor.set_speed_rpm(10)


def test_quick_stop_goes_out_at_once(db, motor_config):
    bus = FakeFullBus(0)
    motor = MotorDriver(bus, db, motor_config)
    motor.quick_stop()  # nothing started yet: still sent
    cmd = decode_cmd(db, bus.sent[-1])
    assert cmd["MotorCmd_QuickStop"] == 1 and cmd["MotorCmd_TargetSpeed"] == 0.0
    motor.enable()
    assert motor.command.quick_stop is False


def test_full_transmit_queue_is_retried_with_a_bound(db, motor_config):
    bus = FakeFullBus(full_for=3)
    motor = MotorDriver(bus, db, motor_config)
    motor.send_backoff_s = 0.0
    motor.poll(0.0)
    assert len(bus.sent) == 1 and motor.health.send_retries == 3
    always_full = FakeFullBus(full_for=10**9)
    motor2 = MotorDriver(always_full, db, motor_config)
    motor2.send_backoff_s = 0.0
    with pytest.raises(SendError, match="still full"):
        motor2.poll(0.0)
    assert always_full.attempts == MotorDriver.send_attempts
    broken = FakeFullBus(0, error=can.CanOperationError("Network is down", errno.ENETDOWN))
    motor3 = MotorDriver(broken, db, motor_config)
    with pytest.raises(SendError, match="Network is down"):
        motor3.poll(0.0)
    assert broken.attempts == 1


def test_realtime_heartbeat_with_send_periodic(db, motor_config):
    channel = f"test-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel, ignore_config=True) as host, \
            can.Bus(interface="virtual", channel=channel, ignore_config=True) as drive:
        motor = MotorDriver(host, db, motor_config)
        sent = []
        motor.on_sent(sent.append)
        motor.start_heartbeat()
        time.sleep(0.25)
        motor.enable()
        motor.set_speed_rpm(42.0)
        time.sleep(0.1)
        motor.close()
        frames = []
        while (m := drive.recv(timeout=0)) is not None:
            frames.append(m)
    cmds = [decode_cmd(db, m) for m in frames]
    beats = [c["MotorCmd_Heartbeat"] for c in cmds]
    assert 8 <= len(frames) <= 25  # ~50 Hz for 0.35 s (loose: a loaded CI machine)
    assert all((b - a) % 256 == 1 for a, b in zip(beats, beats[1:])), beats
    assert any(c["MotorCmd_TargetSpeed"] == 42.0 and c["MotorCmd_Enable"] for c in cmds)
    assert cmds[-1]["MotorCmd_TargetSpeed"] == 0.0 and cmds[-1]["MotorCmd_Enable"] == 0
    assert len(sent) == len(frames)  # every frame sent, periodic ones included, reported
    assert [bytes(m.data) for m in sent] == [bytes(m.data) for m in frames]


def test_driver_on_a_notifier_never_kills_it(db, rig_raw):
    channel = f"test-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel, ignore_config=True) as rx, \
            can.Bus(interface="virtual", channel=channel, ignore_config=True) as tx:
        drivers = DriverSet.from_config(rx, db, rig_raw)
        notifier = can.Notifier(rx, [drivers], timeout=0.01)
        try:
            tx.send(can.Message(arbitration_id=0x101, data=b"\x01", is_extended_id=False))
            tx.send(can.Message(arbitration_id=0x130, data=bytes(8), is_extended_id=False))
            tx.send(can.Message(arbitration_id=0x12345, data=bytes(8)))
            deadline = time.monotonic() + 2.0
            while drivers.health.received < 3 and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            notifier.stop()
        assert notifier.exception is None
        assert drivers.health.received == drivers.accounted() == 3
        assert drivers.lvdt.health.frames == 1


# ----- sample clock property ---------------------------------------------------------------

@settings(max_examples=100, deadline=None)
@given(gaps=st.lists(st.integers(min_value=1, max_value=2000), min_size=1, max_size=60),
       jitter=st.lists(st.floats(min_value=-0.3, max_value=0.3), min_size=61, max_size=61),
       first=st.integers(min_value=0, max_value=255))
def test_sample_clock_recovers_any_gap_sequence(gaps, jitter, first):
    """Counter mod 256 + receive times with +-0.3 period jitter -> exact k and lost count."""
    period = 0.002
    clock = SampleClock(period)
    k = 0
    t_s, lost = clock.update(first, 50.0 + jitter[0] * period)
    t0 = t_s
    for i, gap in enumerate(gaps, 1):
        k += gap
        t_s, lost = clock.update((first + k) % 256, 50.0 + (k + jitter[i]) * period)
        assert lost == gap - 1
        assert t_s == pytest.approx(t0 + k * period, abs=1e-9)
