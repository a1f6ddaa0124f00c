"""The run engine: executes a plan (a generator of messages) on the rig, in the spirit of
bluesky's RunEngine.

- Each message goes to the handler registered for its type; the handler's return value is
  sent back into the plan (``gen.send``), so a plan reacts to outcomes (settled or not, the
  WOB check, a trip). A message without a handler is an error naming it.
- The engine owns time: ``wait(duration, until)`` advances the clock in ticks and checks the
  suspenders (``rig.run.suspenders``) after every tick. A suspender that fires quick-stops
  the motor at once (from the sample callback); the message being executed is abandoned and
  the trip policy (:class:`TripPolicy`) runs: the motor must report zero speed, then no
  suspender's condition may hold for ``hold_off_s``, then the operator confirms; only then is
  the quick stop released and the plan gets :class:`rig.plans.messages.Interrupted` as the
  reply. More than ``max_trips`` trips in a group (a disk stack) abort the run.
- The cleanup always runs: whatever ends the run (the plan, an abort, Ctrl-C or SIGTERM, a
  required sink failing, a bug), the motor is brought to zero and disabled.
- Sinks are declared: a required one (the recorder) failing stops the run safely, an
  optional one (the live view) failing only warns.

How a run ended is its status, and the exit code of ``rig run``: see :data:`EXIT_CODES`.
"""

from __future__ import annotations

import logging
import signal
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from rig.errors import RigError
from rig.plans.messages import (
    Abort,
    Checkpoint,
    Interrupted,
    Msg,
    Note,
    ReadMotor,
    SetMotorSpeed,
    Sleep,
    StopMotor,
)
from rig.run.interlocks import Trip
from rig.run.motor import STOPPED_RPM, TURNING_RPM, DriverMotorControl, MotorControl
from rig.run.sinks import AbortRun, EventSink, ListSink, SinkFailed, Sinks
from rig.run.suspenders import Suspender
from rig.session.clock import Clock
from rig.signals import shielded

log = logging.getLogger("rig.run.engine")


#: Exit code of ``rig run`` by run status (interrupted: 128 + the signal number).
EXIT_CODES = {
    "finished": 0,  # every step done, none tripped
    "tripped": 3,  # every step done, some tripped (quick stop, hold-off, then went on)
    "aborted": 4,  # stopped safely before the end (an interlock, too many trips, a fault...)
    "interrupted": 130,  # Ctrl-C (SIGINT); SIGTERM 143, SIGHUP 129
}


__all__ = [
    "EXIT_CODES", "STOPPED_RPM", "AbortRun", "DriverMotorControl", "EngineOutcome",
    "EventSink", "ListSink", "MotorControl", "RunEngine", "SinkFailed", "Sinks", "TripPolicy",
    "exit_code",
]


def exit_code(status: str, signum: int | None = None) -> int:
    if status == "interrupted" and signum:
        return 128 + int(signum)
    return EXIT_CODES.get(status, 1)


class _Interrupt(Exception):
    def __init__(self, suspender: Suspender, trip: Trip) -> None:
        super().__init__(trip.message)
        self.suspender = suspender
        self.trip = trip


# --------------------------------------------------------------------------- policy, outcome


@dataclass(frozen=True)
class TripPolicy:
    """What happens after a suspender fires (protocol ``interlocks``)."""

    hold_off_s: float = 2.0  # every condition clear this long, motor stopped, before going on
    max_trips: int = 2  # more trips than this in a group (disk stack) abort the run
    on_trip: str = "continue"  # "abort": every trip aborts
    stop_timeout_s: float = 10.0  # the motor must report zero within this after a stop
    resume_timeout_s: float = 10.0  # the conditions must clear within this (then hold-off)


@dataclass
class EngineOutcome:
    status: str  # finished | tripped | aborted | interrupted
    reason: str
    t0_s: float
    t1_s: float
    wall_s: float
    motor_stopped: bool
    trips: list[Trip] = field(default_factory=list)
    signum: int | None = None

    @property
    def exit_code(self) -> int:
        return exit_code(self.status, self.signum)


Handler = Callable[[Any], Any]


class RunEngine:
    """Executes plans on a rig; see the module docstring."""

    def __init__(
        self,
        clock: Clock,
        motor: MotorControl,
        *,
        drivers: Mapping[str, Any],
        suspenders: Sequence[Suspender] = (),
        policy: TripPolicy | None = None,
        operator: Any = None,
        sinks: Sinks | None = None,
        speed_range_rpm: tuple[float, float] = (0.5, 1370.0),
        acceleration_rpm_per_s: float = 120.0,
        required_devices: Iterable[str] = (),
        keyboard: Any = None,
        accelerated: bool = True,
        tick_s: float = 0.02,
    ) -> None:
        self.clock = clock
        self.motor = motor
        self.drivers = drivers
        self.suspenders = list(suspenders)
        self.policy = policy or TripPolicy()
        self.operator = operator
        self.sinks = sinks or Sinks()
        self.speed_range_rpm = speed_range_rpm
        self.acceleration_rpm_per_s = acceleration_rpm_per_s
        self.required_devices = tuple(d for d in required_devices if d in drivers)
        self.keyboard = keyboard
        self.accelerated = accelerated
        self.tick_s = tick_s
        self.handlers: dict[type, Handler] = {}
        self.trips: list[Trip] = []
        self.current_rpm = 0.0
        #: ramp of the controlled stops (StopMotor, pauses); None: the rig's acceleration limit
        self.stop_ramp_rpm_per_s: float | None = None
        self.context: dict[str, Any] = {}  # extra fields of interlock events (e.g. step_id)
        self._pending: tuple[Suspender, Trip, float] | None = None
        self._armed = False  # trips interrupt the plan (False: cleanup, trip policy)
        self._stop_latched = False
        self._late_abort: Trip | None = None
        self._group = ""
        self._group_trips = 0
        self._unsubscribe: list[Callable[[], None]] = []
        #: called with the AbortRun before the cleanup (e.g. to write the tripped step)
        self.on_abort: Callable[[AbortRun], None] | None = None
        for msg_type, handler in (
            (StopMotor, lambda m: self.stop_motor(m.reason)),
            (SetMotorSpeed, lambda m: self.set_speed(m.speed_rpm, m.ramp_rpm_per_s)),
            (Sleep, lambda m: self.wait(m.duration_s)),
            (ReadMotor, lambda m: self.motor.speed_rpm()),
            (Note, lambda m: self.event("operator_note", text=m.text)),
            (Checkpoint, self.checkpoint),
            (Abort, self._abort),
        ):
            self.register(msg_type, handler)

    # ------------------------------------------------------------------ plumbing
    def register(self, msg_type: type, handler: Handler) -> None:
        """Run ``handler(msg)`` for messages of ``msg_type``; its value is the reply."""
        self.handlers[msg_type] = handler

    def now(self) -> float:
        return self.clock.now()

    def event(self, kind: str, t_s: float | None = None, **fields: Any) -> None:
        self.sinks.event(kind, self.now() if t_s is None else t_s, **fields)

    def new_trip_group(self, label: str) -> None:
        """Trips are counted per group (the TOB plan: per disk stack)."""
        self._group, self._group_trips = label, 0

    @staticmethod
    def _abort(msg: Abort) -> None:
        raise AbortRun(msg.reason)

    # ------------------------------------------------------------------ suspenders
    def _attach(self) -> None:
        for s in self.suspenders:
            def fire(trip: Any, s: Any = s) -> None:
                self._fire(s, trip)

            self._unsubscribe += s.attach(self.drivers, fire)

    def _detach(self) -> None:
        for unsubscribe in self._unsubscribe:
            try:
                unsubscribe()
            except Exception:
                pass
        self._unsubscribe.clear()

    def _fire(self, suspender: Suspender, trip: Trip) -> None:
        """A suspender's condition started to hold: stop at once; the loop does the rest."""
        if not self._stop_latched:
            self._stop_latched = True
            try:
                self.motor.quick_stop()
            except Exception as err:
                log.error("quick stop failed: %s", err)
        if self._armed and self._pending is None:
            self._pending = (suspender, trip, self.now())
        elif not self._armed and trip.action == "abort" and self._late_abort is None:
            self._late_abort = trip

    def _poll(self) -> None:
        """After every tick: pending trips, polled suspenders, the keyboard's stop key."""
        if self._pending is None:
            now = self.now()
            for s in self.suspenders:
                trip = s.poll(now)
                if trip is not None:
                    self._fire(s, trip)
                    break
        if self._pending is not None:
            suspender, trip, _ = self._pending
            raise _Interrupt(suspender, trip)
        if self.keyboard is not None and self.keyboard.stop_requested.is_set():
            raise KeyboardInterrupt

    def _after_interrupt(self, intr: _Interrupt) -> Interrupted:
        """The trip policy. Returns the reply for the plan, or raises AbortRun."""
        suspender, trip = intr.suspender, intr.trip
        stop_t = self._pending[2] if self._pending is not None else self.now()
        self._pending = None
        self._armed = False
        self.current_rpm = 0.0
        self._record_trip(trip, stop_t)
        action = trip.action
        if action == "trip" and self.policy.on_trip == "abort":
            action = "abort"
        if action == "abort":
            raise AbortRun(trip.message, trip)
        if action == "trip":
            self._group_trips += 1
            if self._group_trips > self.policy.max_trips:
                where = f" in {self._group}" if self._group else ""
                raise AbortRun(f"{self._group_trips} trips{where} (at most "
                               f"{self.policy.max_trips}); last: {trip.message}", trip)
        else:
            self.event("paused", reason=trip.kind, signal=trip.signal)
            if self.operator is not None:
                self.operator.notify(trip.message)
        self._hold(suspender, trip)
        self._armed = True
        return Interrupted(trip=trip, restart=action == "pause")

    def _hold(self, suspender: Suspender, trip: Trip) -> None:
        """Motor at zero, every condition clear for the hold-off, the operator's yes (and
        still clear after it: else the hold-off starts again)."""
        p = self.policy
        if not self._wait_stopped(p.stop_timeout_s):
            raise AbortRun(f"{trip.message}; the motor did not stop within "
                           f"{p.stop_timeout_s:g} s", trip)
        if self.operator is not None and not suspender.on_stopped(self.operator):
            raise AbortRun(f"{trip.message}; the operator could not clear it", trip)
        while True:
            clear_since = self._wait_clear(trip)
            asked = self.now()
            if self.operator is not None and not self.operator.confirm_restart(trip.message):
                raise AbortRun(f"{trip.message}; the operator did not confirm the restart",
                               trip)
            if self.now() - asked < self.tick_s:  # answered at once (the automatic operator)
                break
            self._sleep_raw(self.tick_s)  # fresh samples, then: did anything hold meanwhile?
            now = self.now()
            if not [s for s in self.suspenders if s.holds(now)] and self._motor_stopped_loose():
                break
        self.motor.clear_quick_stop()
        self._stop_latched = False
        self.event("interlock_cleared", trip=trip.kind, signal=trip.signal,
                   clear_since_s=clear_since, hold_off_s=p.hold_off_s,
                   waited_s=self.now() - trip.t_s, **self.context)
        if trip.action == "pause":
            self.event("resumed", reason="clear", signal=trip.signal)

    def _wait_clear(self, trip: Trip) -> float:
        """Until no condition held and the motor stayed stopped for the hold-off (bounded by
        the resume timeout); returns when the clear time began."""
        p = self.policy
        start = self.now()
        # the conditions must clear within the resume timeout; a hold-off under way at that
        # moment is waited out (a condition holding again then ends the wait: abort)
        deadline = start + p.resume_timeout_s
        clear_since: float | None = None
        while True:
            now = self.now()
            if self._late_abort is not None:
                raise AbortRun(self._late_abort.message, self._late_abort)
            holding = [s.name for s in self.suspenders if s.holds(now)]
            for s in self.suspenders:
                late = s.poll(now)
                if late is not None and late.action == "abort":
                    raise AbortRun(late.message, late)
            rpm = self.motor.speed_rpm()
            if holding or not self._motor_stopped_loose():
                clear_since = None
            elif clear_since is None:
                clear_since = now
            elif now - clear_since >= p.hold_off_s - 1e-9:
                return clear_since
            if now >= deadline and clear_since is None:
                what = ", ".join(holding) if holding else f"the motor at {rpm} rpm"
                raise AbortRun(f"{trip.message}; still not clear ({what}) after "
                               f"{now - start:.3g} s", trip)
            self._sleep_raw(self.tick_s)
            if self.keyboard is not None and self.keyboard.stop_requested.is_set():
                raise KeyboardInterrupt

    def _record_trip(self, trip: Trip, stop_t_s: float) -> None:
        self.trips.append(trip)
        fields = trip.to_event()
        fields.pop("t_s")
        fields["trip"] = fields.pop("kind")
        self.event("interlock_tripped", trip.t_s, stop_commanded_t_s=stop_t_s,
                   group=self._group, group_trips=self._group_trips + (trip.action == "trip"),
                   **self.context, **fields)

    # ------------------------------------------------------------------ time
    def _sleep_raw(self, dt: float) -> None:
        """Advance time without acting on suspenders (while holding, in the cleanup)."""
        self.clock.sleep(dt)

    def wait(self, duration_s: float, until: Callable[[], bool] | None = None) -> bool:
        """Advance time by ``duration_s`` at most (ticks), checking the suspenders after each;
        returns True when ``until()`` became true first."""
        end = self.now() + duration_s
        while True:
            now = self.now()
            if until is not None and until():
                return True
            if now >= end - 1e-9:
                return False
            self.clock.sleep(min(self.tick_s, end - now))
            self._poll()

    # ------------------------------------------------------------------ motor
    def set_speed(self, rpm: float, ramp_rpm_per_s: float) -> None:
        """Command the motor speed. Never while a trip is pending; never outside the rig's
        speed range (0 is stop)."""
        low, high = self.speed_range_rpm
        if rpm != 0.0 and not low <= abs(rpm) <= high:
            raise AbortRun(f"speed {rpm:g} rpm outside the rig limits {low:g}-{high:g} rpm")
        if rpm != 0.0:
            self._poll()  # a pending trip interrupts before anything is commanded
        self.motor.set_speed(rpm, ramp_rpm_per_s)
        self.current_rpm = rpm

    def _motor_stopped_loose(self) -> bool:
        rpm = self.motor.speed_rpm()
        return rpm is not None and abs(rpm) < TURNING_RPM

    def _motor_stopped(self) -> bool:
        rpm = self.motor.speed_rpm()
        return rpm is not None and abs(rpm) < STOPPED_RPM

    def _wait_stopped(self, timeout_s: float) -> bool:
        end = self.now() + timeout_s
        while self.now() < end:
            if self._motor_stopped():
                return True
            self._sleep_raw(self.tick_s)
        return self._motor_stopped()

    def stop_motor(self, reason: str = "plan", ramp_rpm_per_s: float | None = None) -> None:
        """Ramp to zero and wait until stopped (suspenders checked meanwhile)."""
        timeout = self.policy.stop_timeout_s
        self.set_speed(0.0, ramp_rpm_per_s or self.stop_ramp_rpm_per_s
                       or self.acceleration_rpm_per_s)
        self.wait(timeout, until=self._motor_stopped)
        if not self._motor_stopped():
            raise AbortRun(f"the motor did not stop within {timeout:g} s ({reason})")

    def motor_to_zero(self) -> bool:
        """The cleanup that always runs: ramp to zero (quick stop if the ramp does not get
        there), wait until stopped, disable. Never raises; True if the motor stopped."""
        self._armed = False
        accel = self.acceleration_rpm_per_s
        stopped = False
        try:
            try:
                self.motor.set_speed(0.0, accel)
            except Exception as err:
                log.error("could not command zero speed: %s", err)
            timeout = self.policy.stop_timeout_s
            try:
                stopped = self._wait_stopped(timeout)
                if not stopped:
                    self.motor.quick_stop()
                    stopped = self._wait_stopped(timeout)
            except KeyboardInterrupt:  # a second Ctrl-C: still disable below
                stopped = False
        except Exception as err:
            log.error("bringing the motor to zero failed: %s", err)
        finally:
            try:
                self.motor.set_speed(0.0, accel)
                self.motor.disable()
                self.clock.sleep(0.05)  # the disabled command goes out (and is recorded)
            except BaseException as err:
                log.error("could not disable the motor: %s", err)
        self.current_rpm = 0.0
        return stopped

    def wait_for_devices(self, timeout_s: float = 3.0) -> None:
        """Before anything moves: every required device must be talking."""
        end = self.now() + timeout_s
        while True:
            missing = [n for n in self.required_devices
                       if getattr(self.drivers[n], "latest", None) is None]
            if not missing:
                return
            if self.now() >= end:
                raise AbortRun(f"device(s) not present after {timeout_s:g} s: "
                               f"{', '.join(missing)}")
            self._sleep_raw(self.tick_s)

    # ------------------------------------------------------------------ checkpoints
    def checkpoint(self, msg: Checkpoint, **fields: Any) -> None:
        """A safe place: flush the sinks; pause here if the operator asked for it."""
        self.event("checkpoint", label=msg.label, step_id=msg.step_id,
                   stack_index=msg.stack_index, **fields)
        self.sinks.flush()
        if self.keyboard is not None and self.keyboard.pause_requested.is_set():
            self._pause_at_checkpoint()

    def _pause_at_checkpoint(self) -> None:
        self.stop_motor("paused")
        self.event("paused", reason="operator")
        if self.operator is not None:
            self.operator.notify("paused: press r to resume, q to stop")
        while self.keyboard.pause_requested.is_set():
            if self.keyboard.stop_requested.is_set():
                raise KeyboardInterrupt
            self.clock.sleep(self.tick_s)
            if self.accelerated:
                time.sleep(self.tick_s)
        self.event("resumed", reason="operator")

    # ------------------------------------------------------------------ the loop
    def run(self, plan: Iterable[Msg], *, started: Mapping[str, Any] | None = None,
            ended: Callable[[], Mapping[str, Any]] | None = None) -> EngineOutcome:
        """Execute ``plan``; the motor ends at zero whatever happens. ``started`` fields go
        into the ``run_started`` event, ``ended()`` ones into ``run_ended``."""
        wall0 = time.perf_counter()
        t0 = self.now()
        status, reason, signum = "finished", "plan finished", None
        gen = iter(plan)
        self.outcome: EngineOutcome | None = None
        try:
            self.event("run_started", t0, **dict(started or {}))
            self._attach()
            self._armed = True
            self.wait_for_devices()
            self._execute(gen)
            if any(t.action == "trip" for t in self.trips):
                status, reason = "tripped", f"plan finished; {self._tripped_text()}"
        except AbortRun as err:
            status, reason = "aborted", err.reason
            if self.on_abort is not None:
                try:
                    self.on_abort(err)
                except Exception as hook_err:
                    log.error("on_abort failed: %s", hook_err)
        except KeyboardInterrupt as err:
            signum = getattr(err, "signum", int(signal.SIGINT))
            name = signal.Signals(signum).name if signum else "SIGINT"
            status, reason = "interrupted", f"interrupted by {name}" + (
                " (Ctrl-C)" if name == "SIGINT" else "")
            raise
        except BaseException as err:
            status, reason = "aborted", f"error: {err!r}"
            raise
        finally:
            # a stop signal now waits until the run record is complete (rig.signals)
            with shielded():
                close = getattr(gen, "close", None)
                if callable(close):
                    try:
                        close()
                    except Exception as err:
                        log.error("closing the plan failed: %s", err)
                stopped = self.motor_to_zero()
                self._detach()
                t1 = self.now()
                self.outcome = EngineOutcome(status, reason, t0, t1, time.perf_counter() - wall0,
                                             stopped, list(self.trips), signum)
                try:
                    self.event("run_ended", t1, status=status, reason=reason,
                               motor_stopped=stopped, trips=len(self.trips),
                               **dict(ended() if ended else {}))
                    self.sinks.flush()
                except Exception as err:
                    log.error("finishing the run record failed: %s", err)
        return self.outcome

    def _tripped_text(self) -> str:
        n = sum(1 for t in self.trips if t.action == "trip")
        return f"{n} trip(s), the motor stopped and restarted after the hold-off"

    def _execute(self, gen: Any) -> None:
        send = getattr(gen, "send", None)
        reply: Any = None
        while True:
            try:
                msg = send(reply) if send is not None else next(gen)
            except StopIteration:
                if self._pending is not None:  # fired after the plan's last wait
                    suspender, trip, _ = self._pending
                    self._after_interrupt(_Interrupt(suspender, trip))
                return
            handler = self.handlers.get(type(msg))
            if handler is None:
                raise RigError(f"plan message {msg!r}: no handler for {type(msg).__name__} "
                               f"(known: {', '.join(sorted(t.__name__ for t in self.handlers))})")
            try:
                reply = handler(msg)
            except _Interrupt as intr:
                reply = self._after_interrupt(intr)
