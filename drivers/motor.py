"""The motor drive: status frames in, MOTOR_CMD out, with the host heartbeat.

Command policy (limits from rig.yaml ``limits``, checked *before* anything is sent):

- ``set_speed_rpm(rpm)``: non-finite or negative speeds are refused (:class:`LimitError`;
  the rig turns forward only); ``0`` means stop; ``0 < rpm < speed_rpm.min`` is raised to
  the minimum (the slowest the drive can hold); ``rpm > speed_rpm.max`` is clamped to the
  maximum. The value actually commanded is returned.
- ``MotorCmd_Accel`` (the drive's ramp) never exceeds ``limits.acceleration_rpm_per_s``.
- ``quick_stop()`` sets target 0 and the quick-stop bit at once; ``enable()`` releases it.

Sending: in real time :meth:`MotorDriver.start_heartbeat` starts ``bus.send_periodic`` of
MOTOR_CMD at its DBC period with a ``modifier_callback`` that rolls the heartbeat counter
(command changes go out at once and update the task with ``modify_data``). In accelerated
mode the session's clock calls :meth:`MotorDriver.poll` with the simulated time, which sends
the due frame (and any changed command) stamped with that time. A full transmit queue
(socketcan ENOBUFS, errno 105) is retried with a bound, then :class:`SendError`.
"""

from __future__ import annotations

import errno
import math
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import can

from drivers.base import DeviceDriver, Route, config_number
from drivers.batches import FrameBatch, SampleBatch
from drivers.chunks import K_MOTOR
from drivers.codec import value_table
from drivers.devices import RPM_PER_RAD_S
from drivers.errors import DriverError, LimitError, SendError


@dataclass(slots=True)
class MotorStatusSample:
    """Drive status: actual speed, motor torque, state and latched fault."""

    t_s: float
    rx_time_s: float
    counter: int
    speed_rad_s: float
    torque_Nm: float
    state: int
    status: int
    fault_code: int

    @property
    def speed_rpm(self) -> float:
        return self.speed_rad_s * RPM_PER_RAD_S


@dataclass(slots=True, frozen=True)
class MotorCommand:
    """What the host asks of the drive (one MOTOR_CMD frame, heartbeat apart)."""

    target_speed_rpm: float = 0.0
    enable: bool = False
    quick_stop: bool = False
    fault_reset: bool = False
    accel_rpm_per_s: float = 0.0


def is_queue_full(err: BaseException) -> bool:
    """True for a full transmit queue (socketcan ENOBUFS or python-can's 'buffer full')."""
    code = getattr(err, "error_code", None)
    return code == errno.ENOBUFS or "buffer full" in str(err).lower()


class MotorDriver(DeviceDriver[MotorStatusSample]):
    """Motor drive adapter (see the module docstring for the command policy)."""

    device = "motor"
    default_frames = ("MOTOR_STATUS",)
    default_heartbeat = "HB_MOTOR"
    #: Bound of the retry on a full transmit queue, and its first back-off.
    send_attempts = 5
    send_backoff_s = 0.001

    def _setup(self) -> None:
        speed = self.limits.get("speed_rpm")
        if not isinstance(speed, dict):
            raise DriverError("motor driver config: limits.speed_rpm missing")
        self.speed_min_rpm = config_number({"s": speed}, "s", "min")
        self.speed_max_rpm = config_number({"s": speed}, "s", "max")
        self.accel_limit_rpm_per_s = config_number(self.config, "limits", "acceleration_rpm_per_s")
        (frame,) = self.frames
        self._route(frame, ("_ActualSpeed", "_Torque", "_State", "_Status", "_FaultCode",
                            "_Counter"), self._decode_status, batch_hook=self._batch_status)
        command = self.config.get("command", "MOTOR_CMD")
        self._cmd_codec = self.codec.message(command)
        #: ``{code: name}`` of the drive's state and fault code, from the DBC's VAL_ tables
        self.state_names = value_table(self.db, frame, self._signal_named(frame, "_State"))
        self.fault_names = value_table(self.db, frame, self._signal_named(frame, "_FaultCode"))
        self._state_codes = {name: code for code, name in self.state_names.items()}
        self._route(command, ("_TargetSpeed",), self._decode_command_seen, kind="command",
                    range_flag=False, batch_hook=self._batch_command_seen)
        self._cmd_signals = {
            key: name for key, name in zip(
                ("target", "enable", "quick_stop", "fault_reset", "accel", "heartbeat"),
                self._find_cmd_signals())
        }
        #: Nominal MOTOR_CMD period (DBC cycle time).
        self.command_period_s: float = self._cmd_codec.period_s or 0.02
        self._heartbeat_bits = self._heartbeat_patch()
        self._encoded_command: MotorCommand | None = None  # what _encoded_word encodes
        self._encoded_word = 0
        self.command = MotorCommand(accel_rpm_per_s=self.accel_limit_rpm_per_s)
        self.heartbeat_counter = 0
        #: None (nothing sent yet), "realtime", "accelerated" or "suspended"
        self.mode: str | None = None
        self._lock = threading.RLock()
        self._task: Any = None
        self._next_due_index = 0
        self._t0_s: float | None = None
        self._dirty = False
        self._sent_listeners: list[Callable[[can.Message], None]] = []
        self.frames_sent = 0
        self._suspended = False
        self._last_poll_s: float | None = None
        #: Accelerated mode: the clock's ``now`` (set by the session), so that a frame sent at
        #: once (quick stop) carries the simulated time it was sent at.
        self.time_source: Callable[[], float] | None = None

    def _signal_named(self, frame: str, suffix: str) -> str:
        from drivers.base import find_signals

        (name,) = find_signals(self.codec.message(frame), (suffix,))
        return name

    def state_code(self, name: str) -> int:
        """The ``Motor_State`` code of ``name`` (e.g. ``"FAULT"``), from the DBC."""
        try:
            return self._state_codes[name]
        except KeyError:
            raise DriverError(f"motor driver: the DBC has no drive state {name!r} "
                              f"(it has {', '.join(self._state_codes)})") from None

    def state_name(self, code: int) -> str:
        """The DBC's name of a ``Motor_State`` code (the number itself when it has none)."""
        return self.state_names.get(int(code), str(int(code)))

    def fault_name(self, code: int) -> str:
        """The DBC's name of a ``Motor_FaultCode`` (the number itself when it has none)."""
        return self.fault_names.get(int(code), str(int(code)))

    def _find_cmd_signals(self) -> list[str]:
        from drivers.base import find_signals

        return find_signals(self._cmd_codec, ("_TargetSpeed", "_Enable", "_QuickStop",
                                              "_FaultReset", "_Accel", "_Heartbeat"))

    # ----- receiving ------------------------------------------------------------------
    def _decode_status(self, route: Route, values: tuple[Any, ...], msg: can.Message) -> None:
        rpm, torque, state, status, fault, counter, oor = values
        t_s = self._time(route, counter, msg)
        if t_s is None:
            return
        self._flag(oor, False, status)
        self._publish(MotorStatusSample(t_s, msg.timestamp, counter, rpm / RPM_PER_RAD_S,
                                        torque, state, status, fault))

    def _chunk_rule(self, route: Route) -> tuple[int, tuple[float, ...], Any] | None:
        if route.hook == self._decode_status:
            return (K_MOTOR, (RPM_PER_RAD_S,), MotorStatusSample)
        return super()._chunk_rule(route)

    def _batch_status(self, route: Route, values: tuple[Any, ...], frames: FrameBatch) -> None:
        timed = self._timed_batch(route, values, frames, 5)
        if timed is None:
            return
        t_s, rx, (rpm, torque, state, status, fault, counter, oor) = timed
        if oor.any() or status.any():
            self._flag_many(oor, None, status)
        self._publish_batch(SampleBatch(MotorStatusSample, {
            "t_s": t_s, "rx_time_s": rx, "counter": counter, "speed_rad_s": rpm / RPM_PER_RAD_S,
            "torque_Nm": torque, "state": state, "status": status, "fault_code": fault,
        }))

    def _batch_command_seen(self, route: Route, values: tuple[Any, ...],
                            frames: FrameBatch) -> None:
        self.health.commands_seen += len(frames)
        self._note("command_seen", "%s: a MOTOR_CMD from another sender is on the bus",
                   self.name)

    def _decode_command_seen(self, route: Route, values: tuple[Any, ...], msg: can.Message) -> None:
        self.health.commands_seen += 1
        self._note("command_seen", "%s: a MOTOR_CMD from another sender is on the bus",
                   self.name)

    # ----- limits (pure) --------------------------------------------------------------
    def clamp_speed_rpm(self, rpm: float) -> float:
        """The speed that would be commanded for ``rpm`` (raises LimitError if refused)."""
        if isinstance(rpm, bool) or not isinstance(rpm, (int, float)) or not math.isfinite(rpm):
            raise LimitError(f"motor speed must be a finite number of rpm, got {rpm!r}")
        if rpm < 0:
            raise LimitError(f"motor speed {rpm} rpm refused: the rig turns forward only")
        if rpm == 0:
            return 0.0
        return float(min(max(rpm, self.speed_min_rpm), self.speed_max_rpm))

    def clamp_acceleration_rpm_per_s(self, accel: float) -> float:
        """The ramp that would be commanded: > 0, at most the configured limit."""
        if isinstance(accel, bool) or not isinstance(accel, (int, float)) \
                or not math.isfinite(accel) or accel <= 0:
            raise LimitError(f"motor acceleration must be a finite number > 0, got {accel!r}")
        return float(min(accel, self.accel_limit_rpm_per_s))

    # ----- commands -------------------------------------------------------------------
    def set_speed_rpm(self, rpm: float) -> float:
        """Command a target speed (policy in the module docstring); returns what was sent."""
        target = self.clamp_speed_rpm(rpm)
        self._change(target_speed_rpm=target)
        return target

    def set_acceleration_rpm_per_s(self, accel: float) -> float:
        """Set the drive's ramp (clamped to the limit); returns what was sent."""
        value = self.clamp_acceleration_rpm_per_s(accel)
        self._change(accel_rpm_per_s=value)
        return value

    def stop_rotation(self) -> None:
        """Target speed 0 (ramped by the drive). (``stop()`` is python-can's: it closes.)"""
        self._change(target_speed_rpm=0.0)

    def enable(self) -> None:
        """Enable the power stage (releases a quick stop; target stays as it is)."""
        self._change(enable=True, quick_stop=False)

    def disable(self) -> None:
        """Target 0 and power stage off."""
        self._change(enable=False, target_speed_rpm=0.0)

    def quick_stop(self) -> None:
        """Target 0 and the quick-stop bit, sent at once in any mode."""
        self._change(target_speed_rpm=0.0, quick_stop=True, urgent=True)

    def reset_fault(self) -> None:
        """A rising edge of fault-reset in the next frame (cleared after it is sent)."""
        self._change(fault_reset=True)

    def _change(self, *, urgent: bool = False, **fields: Any) -> None:
        if self._closed:
            raise DriverError(f"{self.name}: driver is closed")
        with self._lock:
            self.command = replace(self.command, **fields)
            if self.mode == "realtime":
                self._send_command(None)
            elif urgent:  # at once; in accelerated mode stamped with the clock's sim time
                source = self.time_source
                if source is not None:
                    self._send_command(source())
                else:
                    self._send_command(self._last_poll_s if self.mode == "accelerated" else None)
            else:
                self._dirty = True  # accelerated: goes out at the next poll()

    # ----- frames out -----------------------------------------------------------------
    def encode_command(self, command: MotorCommand, heartbeat: int) -> bytes:
        """The MOTOR_CMD payload for ``command`` (strict: limits checked by the codec too)."""
        s = self._cmd_signals
        return self._cmd_codec.encode({
            s["target"]: command.target_speed_rpm,
            s["enable"]: int(command.enable),
            s["quick_stop"]: int(command.quick_stop),
            s["fault_reset"]: int(command.fault_reset),
            s["accel"]: command.accel_rpm_per_s,
            s["heartbeat"]: heartbeat,
        })

    def _heartbeat_patch(self) -> tuple[int, int] | None:
        """``(shift, payload length)`` if a heartbeat ``hb`` (0..255) is encoded as the raw
        bits ``hb << shift`` of a little-endian integer signal whose range takes every such
        value: then :meth:`_payload` encodes a command once and puts each heartbeat in."""
        sig = self._cmd_codec.signal(self._cmd_signals["heartbeat"])
        if sig.big_endian or not sig.is_integer or sig.signed or sig.raw_max < 0xFF:
            return None
        if (sig.minimum is not None and sig.minimum > 0) or \
                (sig.maximum is not None and sig.maximum < 0xFF):
            return None
        return sig.shift, self._cmd_codec.length

    def _payload(self, command: MotorCommand, heartbeat: int) -> bytes:
        """``encode_command(command, heartbeat)``; the command's other signals are encoded
        once per command (the frozen object), the heartbeat's bits added per frame."""
        bits = self._heartbeat_bits
        if bits is None:
            return self.encode_command(command, heartbeat)
        if command is not self._encoded_command:
            word = int.from_bytes(self.encode_command(command, 0), "little")
            self._encoded_command, self._encoded_word = command, word
        shift, length = bits
        return (self._encoded_word | (heartbeat << shift)).to_bytes(length, "little")

    def _next_frame(self, timestamp: float | None) -> can.Message:
        """The next MOTOR_CMD (heartbeat +1); clears a sent fault reset."""
        self.heartbeat_counter = (self.heartbeat_counter + 1) & 0xFF
        data = self._payload(self.command, self.heartbeat_counter)
        if self.command.fault_reset:
            self.command = replace(self.command, fault_reset=False)
        msg = can.Message(arbitration_id=self._cmd_codec.frame_id, is_extended_id=False,
                          data=data, timestamp=time.time() if timestamp is None else timestamp)
        return msg

    def _send_command(self, timestamp: float | None) -> None:
        msg = self._next_frame(timestamp)
        self._send(msg)
        if self._task is not None:
            # a copy of the payload: the task's modifier edits its message in place
            self._task.modify_data(can.Message(arbitration_id=msg.arbitration_id,
                                               is_extended_id=False, data=bytes(msg.data)))

    def _send(self, msg: can.Message) -> None:
        """bus.send with a bounded retry on a full transmit queue."""
        if self.bus is None:
            raise SendError(f"{self.name}: no bus to send on")
        for attempt in range(self.send_attempts):
            try:
                self.bus.send(msg)
                break
            except can.CanOperationError as err:
                if not is_queue_full(err):
                    self.health.send_errors += 1
                    raise SendError(f"{self.name}: sending MOTOR_CMD failed: {err}") from err
                self.health.send_retries += 1
                if attempt + 1 < self.send_attempts:
                    time.sleep(self.send_backoff_s * 2**attempt)
            except can.CanError as err:
                self.health.send_errors += 1
                raise SendError(f"{self.name}: sending MOTOR_CMD failed: {err}") from err
        else:
            self.health.send_errors += 1
            raise SendError(f"{self.name}: transmit queue still full after "
                            f"{self.send_attempts} attempts")
        self.frames_sent += 1
        self._notify_sent(msg)

    def _notify_sent(self, msg: can.Message) -> None:
        for listener in self._sent_listeners:
            try:
                listener(msg)
            except Exception as err:
                self.health.subscriber_errors += 1
                self._note("sent_listener_error", "%s: sent-frame listener failed: %r",
                           self.name, err)

    def on_sent(self, callback: Callable[[can.Message], None]) -> None:
        """Also hand every frame this driver sends to ``callback`` (e.g. the recorder).

        In real time the periodic heartbeat frames are reported from the send_periodic
        thread, just before they are sent (stamped with ``time.time()``)."""
        self._sent_listeners.append(callback)

    def remove_on_sent(self, callback: Callable[[can.Message], None]) -> None:
        """Undo :meth:`on_sent` (no error if ``callback`` was not registered)."""
        if callback in self._sent_listeners:
            self._sent_listeners.remove(callback)

    # real time ------------------------------------------------------------------------
    def start_heartbeat(self) -> None:
        """Real-time mode: MOTOR_CMD every period with ``bus.send_periodic``."""
        with self._lock:
            if self._task is not None:
                return
            if self.mode == "accelerated":
                raise DriverError(f"{self.name}: already driven by poll() (accelerated mode)")
            if self.bus is None:
                raise SendError(f"{self.name}: no bus to send on")
            self.mode = "realtime"
            first = self._next_frame(None)
            with warnings.catch_warnings():  # socketcan: "falls back to a thread-based task"
                warnings.simplefilter("ignore")
                task = self.bus.send_periodic(first, self.command_period_s,
                                              modifier_callback=self._roll_heartbeat)
            # ThreadBasedCyclicSendTask reads on_error each failure: keep going on a full
            # queue (the next period retries), stop on anything else (the drive then stops
            # itself: its heartbeat watchdog).
            task.on_error = self._periodic_error  # type: ignore[attr-defined]
            self._task = task

    def suspend_heartbeat(self) -> None:
        """Stop sending MOTOR_CMD (the drive's watchdog then stops it): for watchdog tests.

        Afterwards only a quick stop and the final zero command of close() are sent. Not
        undone (make a new driver).
        """
        with self._lock:
            self._suspended = True
            if self._task is not None:
                self._task.stop()
                self._task = None
            if self.mode == "realtime":
                self.mode = "suspended"

    def _roll_heartbeat(self, msg: can.Message) -> None:
        with self._lock:
            self.heartbeat_counter = (self.heartbeat_counter + 1) & 0xFF
            msg.data[:] = self._payload(self.command, self.heartbeat_counter)
            if self.command.fault_reset:
                self.command = replace(self.command, fault_reset=False)
            self.frames_sent += 1
            if self._sent_listeners:  # a copy: the task keeps reusing its message
                self._notify_sent(can.Message(arbitration_id=msg.arbitration_id,
                                              is_extended_id=False, data=bytes(msg.data),
                                              timestamp=time.time()))

    def _periodic_error(self, exc: Exception) -> bool:
        if is_queue_full(exc):
            self.health.send_retries += 1
            return True
        self.health.send_errors += 1
        self._note("periodic_error", "%s: heartbeat task stopped: %r", self.name, exc)
        return False

    # accelerated ----------------------------------------------------------------------
    def poll(self, now_s: float) -> int:
        """Accelerated mode: send the MOTOR_CMD due at ``now_s`` (sim time); returns frames sent.

        Frames are due at ``t0 + n * period`` (integer n, no drift); a changed command is
        sent at once. After a long pause one frame is sent, not the backlog.
        """
        with self._lock:
            if self._closed or self._suspended:
                return 0
            if self.mode == "realtime":
                raise DriverError(f"{self.name}: heartbeat runs in real time (send_periodic)")
            self.mode = "accelerated"
            self._last_poll_s = now_s
            if self._t0_s is None:
                self._t0_s = now_s
                self._next_due_index = 0
            due = self._t0_s + self._next_due_index * self.command_period_s
            if now_s + 1e-12 < due and not self._dirty:
                return 0
            self._dirty = False
            self._send_command(now_s)
            if now_s + 1e-12 >= due:
                self._next_due_index = math.floor(
                    (now_s - self._t0_s) / self.command_period_s + 1e-9) + 1
            return 1

    def _close(self) -> None:
        """Leave the motor at zero: one last frame (target 0, disabled), then stop sending."""
        with self._lock:
            try:
                if self.bus is not None and self.mode is not None:
                    self.command = replace(self.command, target_speed_rpm=0.0, enable=False,
                                           quick_stop=False)
                    stamp = None
                    if self.mode == "accelerated" and self._t0_s is not None:
                        stamp = self._t0_s + self._next_due_index * self.command_period_s
                    self._send(self._next_frame(stamp))
            except Exception as err:  # closing must not fail; the drive's watchdog stops it
                self._note("close_send", "%s: final zero command not sent: %r", self.name, err)
            finally:
                if self._task is not None:
                    self._task.stop()
                    self._task = None
