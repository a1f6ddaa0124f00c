"""The runner of the TOB plan: executes plan messages against the drivers, owns time through
the clock, runs the interlocks (suspenders) and publishes events and results.

Safety: ``TobRunner.run`` wraps the whole plan in ``try/finally``; whatever ends it (the plan
finishing, an interlock abort, a motor fault, a stale device timing out, an operator abort,
Ctrl-C, a recorder failure, a bug) the motor is brought to zero and disabled before it
returns or re-raises (``_motor_to_zero``).

The runner sees the rig through a ``RigHandle`` (clock, motor and sensor drivers, the
simulated rig when there is one); ``rig.commands.run`` builds it from a ``rig.session.core``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rig.config.plan import TobPlanConfig
from rig.errors import RigError, SafetyError
from rig.plans.messages import (
    Average,
    ChangeStack,
    Checkpoint,
    CheckWob,
    FinishStep,
    Msg,
    Note,
    SetSpeed,
    StartStep,
    StepSpec,
    StopMotor,
    WaitSettled,
)
from rig.plans.steady import (
    TWO_PI,
    angle_at,
    check_settled,
    fitted_slope,
    revolution_crossing,
    revolution_target,
    stick_fraction,
    window_stats,
)
from rig.run.interlocks import ForceTorqueLimits, MotorFault, SpindleTravel, StaleDevices, Trip
from rig.run.operator import Operator, describe_stack
from rig.run.results import StepResult

log = logging.getLogger("rig.run.runner")

RAD_S_TO_RPM = 60.0 / TWO_PI
#: Devices the experiment cannot run without (a stale one pauses the run).
REQUIRED_DEVICES = ("motor", "dynamometer", "top_encoder", "bottom_encoder", "lvdt")
#: A device must be stale this long before the run pauses (absorbs host scheduling jitter).
STALE_GRACE_S = 0.2
#: Motor considered stopped below this speed.
STOPPED_RPM = 0.2


# --------------------------------------------------------------------------- rig interface


class Clock(Protocol):
    def now(self) -> float: ...

    def sleep(self, dt_s: float) -> None: ...


class MotorControl(Protocol):
    """What the runner needs of the motor (``rig.session.core`` adapts the motor driver)."""

    def set_speed(self, rpm: float, accel_rpm_per_s: float) -> None: ...

    def quick_stop(self) -> None: ...

    def clear_quick_stop(self) -> None: ...

    def disable(self) -> None: ...

    def speed_rpm(self) -> float | None: ...

    def fault_code(self) -> int: ...


class DriverMotorControl:
    """``MotorControl`` over ``drivers.motor.MotorDriver`` (limits are the driver's too)."""

    def __init__(self, driver: Any) -> None:
        self.driver = driver

    def set_speed(self, rpm: float, accel_rpm_per_s: float) -> None:
        d = self.driver
        d.set_acceleration_rpm_per_s(accel_rpm_per_s)
        if rpm > 0 and not d.command.enable and not d.command.quick_stop:
            d.enable()
        if rpm > 0:
            d.set_speed_rpm(rpm)
        else:
            d.stop_rotation()

    def quick_stop(self) -> None:
        self.driver.quick_stop()

    def clear_quick_stop(self) -> None:
        if self.driver.command.quick_stop:
            self.driver.enable()  # releases the quick stop; the target stays 0

    def disable(self) -> None:
        self.driver.disable()

    def speed_rpm(self) -> float | None:
        latest = self.driver.latest
        return None if latest is None else latest.speed_rpm

    def fault_code(self) -> int:
        latest = self.driver.latest
        if latest is None:
            return 0
        return int(latest.fault_code) or (int(latest.state == 4) * 255)


@dataclass
class RigHandle:
    """The rig as the runner sees it."""

    clock: Clock
    motor: MotorControl
    drivers: Mapping[str, Any]  # name -> driver (subscribe, latest, is_stale)
    simulated_rig: Any = None
    accelerated: bool = True


class EventSink(Protocol):
    def event(self, kind: str, t_s: float | None = None, **fields: Any) -> None: ...

    def step_result(self, result: Mapping[str, Any]) -> None: ...

    def flush(self) -> None: ...


# --------------------------------------------------------------------------- outcomes


class AbortRun(RigError):
    """The run must end now (safely)."""

    def __init__(self, reason: str, trip: Trip | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.trip = trip


class _StepTripped(Exception):
    def __init__(self, trip: Trip) -> None:
        super().__init__(trip.message)
        self.trip = trip


class _StepRestart(Exception):
    """A pause (stale device) interrupted the step: run it again from its start."""


@dataclass
class SettleOutcome:
    settled: bool
    settle_time_s: float
    t_s: float


@dataclass
class StepMeasurement:
    window_start_s: float
    window_end_s: float
    revolutions: float
    tob_mean_Nm: float
    tob_std_Nm: float
    tob_samples: int
    wob_mean_N: float
    wob_std_N: float
    top_speed_mean_rpm: float
    bottom_speed_mean_rpm: float
    bottom_speed_std_rpm: float
    rop_m_per_h: float
    stick_fraction: float


@dataclass
class WobCheck:
    stack_index: int
    n_disks: int
    wob_nominal_N: float
    wob_static_mean_N: float
    wob_static_std_N: float
    deviation_fraction: float  # of the Fz change across the disk change (drift-free)
    absolute_deviation_fraction: float  # of the absolute reading (includes drift)
    drift_offset_N: float  # Fz reading minus nominal before the change (0 for the first)
    ok: bool
    accepted: bool


@dataclass
class RunSummary:
    session: str
    status: str  # "finished" | "aborted" | "interrupted"
    reason: str
    results: list[StepResult]
    wob_checks: list[WobCheck]
    duration_sim_s: float
    wall_s: float
    trips: list[Trip] = field(default_factory=list)

    @property
    def steps(self) -> int:
        return len(self.results)

    @property
    def settled(self) -> int:
        return sum(1 for r in self.results if r.settled)

    @property
    def tripped(self) -> int:
        return sum(1 for r in self.results if r.tripped)


class NullSink:
    """Events and results go nowhere (dry runs, some tests)."""

    def event(self, kind: str, t_s: float | None = None, **fields: Any) -> None:
        pass

    def step_result(self, result: Mapping[str, Any]) -> None:
        pass

    def flush(self) -> None:
        pass


class ListSink(NullSink):
    """Keeps events and results in memory (tests)."""

    def __init__(self) -> None:
        self.events: list[dict[str, Any]] = []
        self.results: list[dict[str, Any]] = []

    def event(self, kind: str, t_s: float | None = None, **fields: Any) -> None:
        self.events.append({"kind": kind, "t_s": t_s, **fields})

    def step_result(self, result: Mapping[str, Any]) -> None:
        self.results.append(dict(result))


# --------------------------------------------------------------------------- sample buffers


class _Series:
    """Sample columns of one signal group, appended from driver callbacks (cheap)."""

    __slots__ = ("a", "b", "t")

    def __init__(self) -> None:
        self.t: list[float] = []
        self.a: list[float] = []
        self.b: list[float] = []

    def clear(self) -> None:
        self.t.clear()
        self.a.clear()
        self.b.clear()

    def _length(self) -> int:
        """Rows complete in every column (a callback may be appending on another thread)."""
        return min(len(self.t), len(self.a), len(self.b))

    def tail(self, since_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Columns of the samples with ``t >= since_s`` (searched from the end)."""
        t = self.t
        n = self._length()
        i = n
        while i > 0 and t[i - 1] >= since_s:
            i = max(i - 256, 0)
        ta = np.asarray(t[i:n], dtype=float)
        lo = int(np.searchsorted(ta, since_s, side="left"))
        return (
            ta[lo:],
            np.asarray(self.a[i + lo : n], dtype=float),
            np.asarray(self.b[i + lo : n], dtype=float),
        )

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self._length()
        return (
            np.asarray(self.t[:n], dtype=float),
            np.asarray(self.a[:n], dtype=float),
            np.asarray(self.b[:n], dtype=float),
        )


# --------------------------------------------------------------------------- the runner


class TobRunner:
    """Executes a TOB plan (see ``rig.plans.tob``) on a rig."""

    def __init__(
        self,
        cfg: TobPlanConfig,
        rig: RigHandle,
        operator: Operator,
        *,
        session: str,
        sinks: Sequence[EventSink] = (),
        progress: Any = None,
        keyboard: Any = None,
        checkpoint_path: str | Path | None = None,
        previous_results: Iterable[StepResult] = (),
        recording: str = "",
        tick_s: float = 0.02,
        on_result: Callable[[StepResult], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.rig = rig
        self.clock = rig.clock
        self.motor = rig.motor
        self.operator = operator
        self.session = session
        self.sinks = list(sinks) or [NullSink()]
        self.progress = progress
        self.keyboard = keyboard
        self.checkpoint_path = Path(checkpoint_path) if checkpoint_path else None
        self.recording = recording
        self.tick_s = tick_s
        self.on_result = on_result
        self.previous_results = list(previous_results)
        self.results: list[StepResult] = []
        self.wob_checks: list[WobCheck] = []
        self.trips: list[Trip] = []
        self.done_ids: set[str] = {r.step_id for r in self.previous_results}
        # interlocks
        self.limits = ForceTorqueLimits(cfg.limits)
        self.spindle = SpindleTravel(cfg.limits)
        self.stale = StaleDevices(
            [d for d in REQUIRED_DEVICES if d in rig.drivers], cfg.interlocks.stale_timeout_s
        )
        self.motor_fault = MotorFault()
        self._pending_trip: Trip | None = None
        self._stale_since: float | None = None
        self._stopping = False
        # buffers: dyn (t, mz, fz), top/bottom (t, rpm, angle), lvdt (t, position, rx time)
        self.dyn = _Series()
        self.top = _Series()
        self.bottom = _Series()
        self.lvdt = _Series()
        self._unsubscribe: list[Callable[[], None]] = []
        self._current_rpm = 0.0
        self._step_started_s = 0.0
        self._last_stack: Any = None
        self._wob_before: tuple[float, float] | None = None

    # ------------------------------------------------------------------ publishing
    def _event(self, kind: str, t_s: float | None = None, **fields: Any) -> None:
        when = self.clock.now() if t_s is None else t_s
        for sink in self.sinks:
            try:
                sink.event(kind, when, **fields)
            except Exception as err:
                if _is_recorder(sink):
                    raise
                log.warning("event sink %r failed: %s", sink, err)

    def _flush(self) -> None:
        for sink in self.sinks:
            if not hasattr(sink, "flush"):
                continue
            try:
                sink.flush()
            except Exception as err:
                if _is_recorder(sink):
                    raise
                log.warning("sink %r failed to flush: %s", sink, err)

    def _publish_result(self, result: StepResult) -> None:
        data = result.to_dict()
        for sink in self.sinks:
            try:
                sink.step_result(data)
            except Exception as err:
                if _is_recorder(sink):
                    raise
                log.warning("result sink %r failed: %s", sink, err)

    # ------------------------------------------------------------------ subscriptions
    def _subscribe(self) -> None:
        d = self.rig.drivers
        limits = self.limits
        dyn_t, dyn_a, dyn_b = self.dyn.t.append, self.dyn.a.append, self.dyn.b.append

        def on_dyn(s: Any) -> None:
            dyn_t(s.t_s)
            dyn_a(s.mz_Nm)
            dyn_b(s.fz_N)
            mz = s.mz_Nm
            if mz > limits.tob_limit_Nm or mz < -limits.tob_limit_Nm or not (
                limits.wob_min_N <= s.fz_N <= limits.wob_max_N
            ) or abs(s.fx_N) > limits.lateral_N or abs(s.fy_N) > limits.lateral_N:
                trip = limits.check_dynamometer(s.t_s, s.fz_N, mz, s.fx_N, s.fy_N)
                if trip is not None:
                    self._trip_now(trip)

        def encoder_callback(series: _Series) -> Callable[[Any], None]:
            t, a, b = series.t.append, series.a.append, series.b.append

            def on_encoder(s: Any) -> None:
                t(s.t_s)
                a(s.speed_rad_s * RAD_S_TO_RPM)
                b(s.angle_rad)

            return on_encoder

        lv_t, lv_a, lv_b = self.lvdt.t.append, self.lvdt.a.append, self.lvdt.b.append
        spindle = self.spindle

        def on_lvdt(s: Any) -> None:
            lv_t(s.t_s)
            lv_a(s.position_m)
            lv_b(s.rx_time_s)
            if not spindle.low_m <= s.position_m <= spindle.high_m:
                trip = spindle.check(s.t_s, s.position_m)
                if trip is not None:
                    self._trip_now(trip)

        def on_motor(s: Any) -> None:
            torque = getattr(s, "torque_Nm", 0.0)
            if abs(torque) > limits.motor_torque_Nm:
                trip = limits.check_motor_torque(s.t_s, torque)
                if trip is not None:
                    self._trip_now(trip)

        wiring = (
            ("dynamometer", on_dyn),
            ("top_encoder", encoder_callback(self.top)),
            ("bottom_encoder", encoder_callback(self.bottom)),
            ("lvdt", on_lvdt),
            ("motor", on_motor),
        )
        for name, callback in wiring:
            driver = d.get(name)
            if driver is not None:
                self._unsubscribe.append(driver.subscribe(callback))

    def _unsubscribe_all(self) -> None:
        for unsubscribe in self._unsubscribe:
            try:
                unsubscribe()
            except Exception:
                pass
        self._unsubscribe.clear()

    def _clear_buffers(self) -> None:
        for s in (self.dyn, self.top, self.bottom, self.lvdt):
            s.clear()

    # ------------------------------------------------------------------ interlocks
    def _trip_now(self, trip: Trip) -> None:
        """Called from a sample callback: stop at once, the main loop handles the rest."""
        if self._pending_trip is not None or self._stopping:
            return
        self._pending_trip = trip
        self._trip_stop_t_s = self.clock.now()
        try:
            self.motor.quick_stop()
        except Exception as err:
            log.error("quick stop failed: %s", err)

    def _poll_interlocks(self) -> None:
        """After every clock tick: trips from callbacks, motor faults, stale devices, keys."""
        if self._pending_trip is not None:
            raise _StepTripped(self._pending_trip)
        now = self.clock.now()
        fault = _safe_int(self.motor.fault_code())
        fault_trip = self.motor_fault.check(now, fault) if fault else None
        if fault_trip is not None:
            self._record_trip(fault_trip, stop_t_s=now)
            raise AbortRun(fault_trip.message, fault_trip)
        if self.keyboard is not None and self.keyboard.stop_requested.is_set():
            raise KeyboardInterrupt
        stale = self.stale.stale(self._health(now))
        if stale:
            if self._stale_since is None:
                self._stale_since = now
            elif now - self._stale_since >= STALE_GRACE_S:
                self._suspend_for_stale(stale)
        else:
            self._stale_since = None

    def _health(self, now: float) -> dict[str, bool]:
        out = {}
        for name in self.stale.devices:
            driver = self.rig.drivers[name]
            try:
                out[name] = bool(driver.is_stale(now))
            except Exception:
                out[name] = True
        return out

    def _record_trip(self, trip: Trip, stop_t_s: float) -> None:
        self.trips.append(trip)
        fields = trip.to_event()
        fields.pop("t_s")
        fields["trip"] = fields.pop("kind")
        self._event(
            "interlock_tripped",
            trip.t_s,
            stop_commanded_t_s=stop_t_s,
            step_id=getattr(self, "_step_id", None),
            **fields,
        )

    def _suspend_for_stale(self, names: list[str]) -> None:
        """A suspender: stop, pause until every device is back, then restart the step."""
        now = self.clock.now()
        trip = self.stale.trip(now, names)
        self._stopping = True
        try:
            self.motor.quick_stop()
        finally:
            self._stopping = False
        self._record_trip(trip, stop_t_s=now)
        self._event("paused", now, reason="stale", devices=names)
        self.operator.notify(trip.message)
        deadline = now + self.stale.timeout_s
        while True:
            self._sleep_raw(self.tick_s)
            now = self.clock.now()
            if not self.stale.stale(self._health(now)):
                break
            if now >= deadline:
                raise AbortRun(
                    f"device(s) {', '.join(names)} stale for more than "
                    f"{self.stale.timeout_s:g} s", trip
                )
        self._stale_since = None
        self._pending_trip = None
        self._event("resumed", now, reason="devices back", devices=names)
        self.motor.clear_quick_stop()
        raise _StepRestart()

    # ------------------------------------------------------------------ time
    def _sleep_raw(self, dt: float) -> None:
        """Advance time without running the interlocks (while suspended)."""
        self.clock.sleep(dt)

    def _wait(self, duration_s: float, until: Callable[[], bool] | None = None) -> bool:
        """Advance time by ``duration_s`` at most (ticks), running the interlocks; returns True
        when ``until()`` became true first."""
        end = self.clock.now() + duration_s
        while True:
            now = self.clock.now()
            if until is not None and until():
                return True
            if now >= end - 1e-9:
                return False
            self.clock.sleep(min(self.tick_s, end - now))
            self._poll_interlocks()

    # ------------------------------------------------------------------ motor
    def _wait_stopped(self, timeout_s: float) -> bool:
        def stopped() -> bool:
            rpm = self.motor.speed_rpm()
            return rpm is not None and abs(rpm) < STOPPED_RPM

        end = self.clock.now() + timeout_s
        while self.clock.now() < end:
            if stopped():
                return True
            self.clock.sleep(self.tick_s)
        return stopped()

    def _stop_motor(self, reason: str) -> None:
        self.motor.set_speed(0.0, self.cfg.ramp_rpm_per_s)
        self._current_rpm = 0.0
        end = self.clock.now() + self.cfg.interlocks.stop_timeout_s
        self._wait(
            self.cfg.interlocks.stop_timeout_s,
            until=lambda: abs(self.motor.speed_rpm() or 0.0) < STOPPED_RPM,
        )
        if abs(self.motor.speed_rpm() or 0.0) >= STOPPED_RPM and self.clock.now() >= end:
            raise AbortRun(f"the motor did not stop within {self.cfg.interlocks.stop_timeout_s:g}"
                           f" s ({reason})")

    def _motor_to_zero(self) -> bool:
        """The wrapper that always runs: ramp the motor to zero (quick stop if the ramp does
        not get there), wait until stopped, disable. Never raises; returns True if stopped."""
        self._stopping = True
        stopped = False
        try:
            try:
                self.motor.set_speed(0.0, self.cfg.limits.acceleration_rpm_per_s)
            except Exception as err:
                log.error("could not command zero speed: %s", err)
            timeout = self.cfg.interlocks.stop_timeout_s
            try:
                stopped = self._wait_stopped(timeout)
            except KeyboardInterrupt:
                stopped = False
            if not stopped:
                self.motor.quick_stop()
                try:
                    stopped = self._wait_stopped(timeout)
                except KeyboardInterrupt:
                    stopped = False
        except Exception as err:
            log.error("bringing the motor to zero failed: %s", err)
        finally:
            try:
                self.motor.set_speed(0.0, self.cfg.limits.acceleration_rpm_per_s)
                self.motor.disable()
                self.clock.sleep(0.05)  # the disabled command goes out (and is recorded)
            except BaseException as err:
                log.error("could not disable the motor: %s", err)
        return stopped

    # ------------------------------------------------------------------ messages
    def run(self, plan: Iterable[Msg]) -> RunSummary:
        """Execute ``plan``; the motor ends at zero whatever happens."""
        wall0 = time.perf_counter()
        t0 = self.clock.now()
        status, reason = "finished", "plan finished"
        self._event(
            "run_started",
            t0,
            session=self.session,
            protocol=self.cfg.path,
            resumed_steps=len(self.previous_results),
            operator=self.operator.name,
            recording=self.recording,
        )
        self._subscribe()
        gen = iter(plan)
        try:
            self._wait_for_devices()
            self._execute(gen)
        except AbortRun as err:
            status, reason = "aborted", err.reason
        except KeyboardInterrupt:
            status, reason = "interrupted", "interrupted by the user (Ctrl-C)"
            raise
        except BaseException as err:
            status, reason = "aborted", f"error: {err!r}"
            raise
        finally:
            close = getattr(gen, "close", None)
            if callable(close):
                close()
            stopped = self._motor_to_zero()
            self._unsubscribe_all()
            t1 = self.clock.now()
            summary = RunSummary(
                session=self.session,
                status=status,
                reason=reason,
                results=self.previous_results + self.results,
                wob_checks=self.wob_checks,
                duration_sim_s=t1 - t0,
                wall_s=time.perf_counter() - wall0,
                trips=self.trips,
            )
            self.summary = summary
            try:
                self._write_checkpoint(status)
                self._event(
                    "run_ended",
                    t1,
                    status=status,
                    reason=reason,
                    motor_stopped=stopped,
                    steps=summary.steps,
                    settled=summary.settled,
                    tripped=summary.tripped,
                )
                self._flush()
            except Exception as err:
                log.error("finishing the run record failed: %s", err)
        return summary

    def _wait_for_devices(self, timeout_s: float = 3.0) -> None:
        """Before anything moves: every required device must be talking."""
        end = self.clock.now() + timeout_s
        while True:
            missing = [
                name for name in self.stale.devices
                if getattr(self.rig.drivers[name], "latest", None) is None
            ]
            if not missing:
                return
            if self.clock.now() >= end:
                raise AbortRun(f"device(s) not present after {timeout_s:g} s: "
                               f"{', '.join(missing)}")
            self.clock.sleep(self.tick_s)

    def _execute(self, gen: Iterable[Msg]) -> None:
        it = iter(gen)
        for msg in it:
            if isinstance(msg, StartStep):
                group: list[Msg] = [msg]
                for inner in it:
                    group.append(inner)
                    if isinstance(inner, FinishStep):
                        break
                self._run_step(msg.step, group)
            elif isinstance(msg, StopMotor):
                self._retrying(partial(self._stop_motor, msg.reason))
            elif isinstance(msg, ChangeStack):
                self._retrying(partial(self._change_stack, msg))
            elif isinstance(msg, CheckWob):
                self._retrying(partial(self._check_wob, msg))
            elif isinstance(msg, Checkpoint):
                self._checkpoint(msg)
            elif isinstance(msg, Note):
                self._event("operator_note", text=msg.text)
            else:
                raise RigError(f"plan message {msg!r} outside a step")

    def _retrying(self, action: Callable[[], None]) -> None:
        """Run a message outside a step; a pause (stale device) runs it again; a trip with
        the motor stopped (between steps) aborts."""
        for _ in range(6):
            try:
                action()
                return
            except _StepRestart:
                continue
            except _StepTripped as tripped:
                self._record_trip(tripped.trip, self.clock.now())
                self._pending_trip = None
                raise AbortRun(f"interlock between steps: {tripped.trip.message}", tripped.trip) from None
        raise AbortRun("paused too often between steps")

    # ------------------------------------------------------------------ steps
    def _run_step(self, step: StepSpec, group: list[Msg]) -> None:
        restarts = 0
        while True:
            try:
                result = self._step_once(step, group)
                break
            except _StepRestart:
                restarts += 1
                if restarts > 5:
                    raise AbortRun(f"step {step.step_id} restarted {restarts} times") from None
            except _StepTripped as tripped:
                result = self._handle_trip(step, tripped.trip)
                break
        self._finish_step(step, result)

    def _step_once(self, step: StepSpec, group: list[Msg]) -> StepResult:
        settle: SettleOutcome | None = None
        meas: StepMeasurement | None = None
        self._step_id = step.step_id
        for msg in group:
            if isinstance(msg, StartStep):
                self._start_step(step)
            elif isinstance(msg, SetSpeed):
                self._set_speed(msg)
            elif isinstance(msg, WaitSettled):
                settle = self._wait_settled(step)
            elif isinstance(msg, Average):
                meas = self._average(step)
            elif isinstance(msg, FinishStep):
                pass
            elif isinstance(msg, Note):
                self._event("operator_note", text=msg.text, step_id=step.step_id)
        return self._make_result(step, settle, meas, tripped=False)

    def _start_step(self, step: StepSpec) -> None:
        self._clear_buffers()
        self._step_started_s = self.clock.now()
        self._event(
            "step_started",
            step_id=step.step_id,
            step_index=step.step_index,
            stack_index=step.stack.index,
            speed_cmd_rpm=step.speed_cmd_rpm,
            direction=step.direction,
            repeat=step.repeat,
        )
        if self.progress is not None:
            self.progress.step_started(step)

    def _set_speed(self, msg: SetSpeed) -> None:
        if not self.cfg.limits.speed_min_rpm <= msg.speed_rpm <= self.cfg.limits.speed_max_rpm:
            raise AbortRun(f"speed {msg.speed_rpm} rpm outside the rig limits")  # never sent
        self._ramp_s = abs(msg.speed_rpm - self._current_rpm) / msg.ramp_rpm_per_s
        self.motor.set_speed(msg.speed_rpm, msg.ramp_rpm_per_s)
        self._current_rpm = msg.speed_rpm
        self._step_started_s = self.clock.now()

    def _wait_settled(self, step: StepSpec) -> SettleOutcome:
        c = self.cfg.settle
        t_start = self._step_started_s
        ramp_s = getattr(self, "_ramp_s", 0.0)
        first_check = t_start + ramp_s + c.min_s
        give_up = t_start + ramp_s + c.max_s
        self._wait(max(0.0, first_check - self.clock.now()))
        while True:
            now_s = self._latest_sample_time()
            since = now_s - 2.0 * c.window_s - 0.01
            dt, dmz, _ = self.dyn.tail(since)
            bt, brpm, _ = self.bottom.tail(since)
            check = check_settled(c, now_s, dt, dmz, bt, brpm)
            if check.settled or self.clock.now() >= give_up:
                outcome = SettleOutcome(check.settled, self.clock.now() - t_start, now_s)
                self._event(
                    "step_settled",
                    now_s,
                    step_id=step.step_id,
                    settled=check.settled,
                    settle_time_s=outcome.settle_time_s,
                    **{k: _finite(v) for k, v in check.to_dict().items() if k != "settled"},
                )
                return outcome
            self._wait(min(c.check_every_s, max(give_up - self.clock.now(), 1e-3)))

    def _latest_sample_time(self) -> float:
        for series in (self.bottom, self.dyn):
            if series.t:
                return series.t[-1]
        return self.clock.now()

    def _average(self, step: StepSpec) -> StepMeasurement:
        a = self.cfg.averaging
        # the window starts at the newest bottom-encoder sample: whole turns from its angle
        self._wait(0.0, until=lambda: bool(self.bottom.t))
        while not self.bottom.t:
            self._wait(self.tick_s)
        t_start = self.bottom.t[-1]
        angle0 = self.bottom.b[-1]
        t_end: float | None = None
        revolutions = 0.0
        target: int | None = None
        while True:
            t_last = self.bottom.t[-1]
            revs = (self.bottom.b[-1] - angle0) / TWO_PI
            if target is None and t_last - t_start >= a.min_s:
                # fixed once known: the turns made in min_s, rounded up, at least N
                bt, _, bang = self.bottom.tail(t_start)
                at_min = angle_at(bt, bang, t_start + a.min_s)
                turns = (at_min - angle0) / TWO_PI if at_min is not None else revs
                target = revolution_target(turns, a.min_revolutions)
            if target is not None and revs >= target:
                bt, _, bang = self.bottom.tail(t_start)
                t_end = revolution_crossing(bt, bang, angle0, target)
                if t_end is not None:
                    revolutions = float(target)
                    break
            if t_last - t_start >= a.max_s:
                t_end = t_last
                revolutions = revs
                break
            # sleep until about when the target is reached (bounded), to keep checks rare
            rate = max(revs / max(t_last - t_start, 1e-6), 1e-6)
            goal = target if target is not None else max(a.min_revolutions, rate * a.min_s)
            guess = max((goal - revs) / rate, a.min_s - (t_last - t_start), self.tick_s)
            self._wait(min(guess, 1.0, a.max_s))
        # every device must have delivered samples up to the window's end
        self._wait(
            1.0,
            until=lambda: bool(self.dyn.t)
            and self.dyn.t[-1] >= t_end
            and bool(self.top.t)
            and self.top.t[-1] >= t_end,
        )
        return self._measure(t_start, t_end, revolutions)

    def _measure(self, t0: float, t1: float, revolutions: float) -> StepMeasurement:
        dt, dmz, dfz = self.dyn.arrays()
        tob = window_stats(dt, dmz, t0, t1)
        wob = window_stats(dt, dfz, t0, t1)
        tt, trpm, _ = self.top.arrays()
        bt, brpm, _ = self.bottom.arrays()
        top = window_stats(tt, trpm, t0, t1)
        bot = window_stats(bt, brpm, t0, t1)
        lt, lpos, _ = self.lvdt.arrays()
        sel = (lt >= t0) & (lt < t1)
        rop = fitted_slope(lt[sel], lpos[sel]) * 3600.0 if sel.sum() >= 2 else math.nan
        tsel = (tt >= t0) & (tt < t1)
        bsel = (bt >= t0) & (bt < t1)
        frac = stick_fraction(
            trpm[tsel], brpm[bsel], self.cfg.interlocks.stick_slip_speed_fraction
        )
        return StepMeasurement(
            window_start_s=t0,
            window_end_s=t1,
            revolutions=revolutions,
            tob_mean_Nm=tob.mean,
            tob_std_Nm=tob.std,
            tob_samples=tob.n,
            wob_mean_N=wob.mean,
            wob_std_N=wob.std,
            top_speed_mean_rpm=top.mean,
            bottom_speed_mean_rpm=bot.mean,
            bottom_speed_std_rpm=bot.std,
            rop_m_per_h=rop,
            stick_fraction=frac,
        )

    def _make_result(
        self,
        step: StepSpec,
        settle: SettleOutcome | None,
        meas: StepMeasurement | None,
        tripped: bool,
        trip: Trip | None = None,
    ) -> StepResult:
        nan = math.nan
        m = meas
        stick = m.stick_fraction if m is not None else 0.0
        return StepResult(
            session=self.session,
            stack_index=step.stack.index,
            n_disks=step.stack.n_disks,
            wob_nominal_N=step.stack.wob_nominal_N,
            wob_mean_N=m.wob_mean_N if m else nan,
            wob_std_N=m.wob_std_N if m else nan,
            speed_cmd_rpm=step.speed_cmd_rpm,
            top_speed_mean_rpm=m.top_speed_mean_rpm if m else nan,
            bottom_speed_mean_rpm=m.bottom_speed_mean_rpm if m else nan,
            tob_mean_Nm=m.tob_mean_Nm if m else nan,
            tob_std_Nm=m.tob_std_Nm if m else nan,
            revolutions=m.revolutions if m else 0.0,
            rop_m_per_h=m.rop_m_per_h if m else nan,
            settled=bool(settle.settled) if settle else False,
            settle_time_s=settle.settle_time_s if settle else nan,
            window_start_s=m.window_start_s if m else nan,
            window_end_s=m.window_end_s if m else nan,
            tripped=tripped,
            stick_slip=stick > self.cfg.interlocks.stick_slip_time_fraction,
            step_id=step.step_id,
            step_index=step.step_index,
            repeat=step.repeat,
            direction=step.direction,
            bottom_speed_std_rpm=m.bottom_speed_std_rpm if m else nan,
            tob_samples=m.tob_samples if m else 0,
            stick_fraction=stick,
            trip_reason=trip.message if trip else "",
            recording=self.recording,
        )

    def _handle_trip(self, step: StepSpec, trip: Trip) -> StepResult:
        """An interlock fired during the step (the quick stop is already sent)."""
        self._record_trip(trip, stop_t_s=getattr(self, "_trip_stop_t_s", self.clock.now()))
        self._pending_trip = None
        self._stopping = True
        try:
            self._wait_stopped(self.cfg.interlocks.stop_timeout_s)
        finally:
            self._stopping = False
        self._current_rpm = 0.0
        result = self._make_result(step, None, None, tripped=True, trip=trip)
        if trip.kind == "spindle":
            if not self.operator.reset_spindle():
                self._finish_step(step, result)
                raise AbortRun(f"{trip.message}; the operator could not reset the spindle", trip)
            self._event("operator_note", text="spindle reset by the operator")
        elif trip.action == "abort" or self.cfg.interlocks.on_trip == "abort":
            self._finish_step(step, result)
            raise AbortRun(trip.message, trip)
        self.motor.clear_quick_stop()
        return result

    def _finish_step(self, step: StepSpec, result: StepResult) -> None:
        if step.step_id in self.done_ids:
            return
        self.results.append(result)
        self.done_ids.add(step.step_id)
        self._publish_result(result)
        self._event(
            "step_done",
            result.window_end_s if math.isfinite(result.window_end_s) else None,
            step_id=step.step_id,
            tob_mean_Nm=_finite(result.tob_mean_Nm),
            settled=result.settled,
            tripped=result.tripped,
            stick_slip=result.stick_slip,
        )
        if self.on_result is not None:
            self.on_result(result)
        if self.progress is not None:
            self.progress.step_done(step, result)

    # ------------------------------------------------------------------ stacks
    def _change_stack(self, msg: ChangeStack) -> None:
        rpm = self.motor.speed_rpm()
        if rpm is None or abs(rpm) >= STOPPED_RPM:
            self._stop_motor("stack change")
            rpm = self.motor.speed_rpm()
            if rpm is None or abs(rpm) >= STOPPED_RPM:
                raise SafetyError(f"disk change refused: the motor is turning ({rpm} rpm)")
        self.motor.disable()
        self._wob_before = None
        if self._last_stack is not None:  # Fz under the old stack, for the drift-free check
            mean, _ = self._static_fz()
            self._wob_before = (mean, self._last_stack.wob_nominal_N)
        stack = msg.stack
        self.operator.notify(f"put {describe_stack(stack)} on the BHA")
        if self.progress is not None:
            self.progress.stack_changed(stack)
        self.operator.change_stack(stack)
        self._event(
            "stack_changed",
            stack_index=stack.index,
            n_disks=stack.n_disks,
            wob_nominal_N=stack.wob_nominal_N,
            operator=self.operator.name,
        )
        self._last_stack = stack

    def _static_fz(self) -> tuple[float, float]:
        """Mean and std of the dynamometer Fz, motor stopped (after ``settle_s``)."""
        w = self.cfg.wob_check
        self._wait(w.settle_s)
        self._clear_buffers()
        self._wait(w.average_s)
        _, _, fz = self.dyn.arrays()
        if not fz.size:
            return math.nan, math.nan
        return float(fz.mean()), float(fz.std())

    def _check_wob(self, msg: CheckWob) -> None:
        """Static WOB against nominal. Two comparisons: the change of Fz across the disk change
        against the change of nominal WOB (``tolerance_fraction``; free of the charge
        amplifier's slow drift), and the absolute reading (``absolute_tolerance_fraction``,
        looser: it includes the drift accumulated since the start)."""
        stack = msg.stack
        w = self.cfg.wob_check
        before = self._wob_before
        while True:
            mean, std = self._static_fz()
            nominal = stack.wob_nominal_N
            absolute_dev = abs(mean - nominal) / nominal
            if before is not None and math.isfinite(before[0]):
                change = mean - before[0]
                expected = nominal - before[1]
                dev = abs(change - expected) / nominal
                offset = before[0] - before[1]
            else:
                dev, offset = absolute_dev, 0.0
            ok = (
                math.isfinite(mean)
                and dev <= w.tolerance_fraction
                and absolute_dev <= w.absolute_tolerance_fraction
            )
            accepted = ok
            if not ok:
                answer = self.operator.wob_check_failed(stack, mean)
                if answer == "retry":
                    self._event("operator_note", text=f"WOB check retried ({mean:.1f} N)")
                    continue
                accepted = answer == "accept" or w.on_fail == "warn"
            check = WobCheck(stack.index, stack.n_disks, nominal, mean, std, dev,
                             absolute_dev, offset, ok, accepted)
            self.wob_checks.append(check)
            self._event("wob_checked", **{k: _finite(v) for k, v in asdict(check).items()})
            if not accepted:
                raise AbortRun(
                    f"static WOB {mean:.1f} N does not match {describe_stack(stack)}: "
                    f"{dev * 100:.1f} % off (tolerance {w.tolerance_fraction * 100:g} %), "
                    f"absolute {absolute_dev * 100:.1f} % off (tolerance "
                    f"{w.absolute_tolerance_fraction * 100:g} %)"
                )
            return

    # ------------------------------------------------------------------ checkpoints
    def _checkpoint(self, msg: Checkpoint) -> None:
        self._event("checkpoint", label=msg.label, step_id=msg.step_id,
                    stack_index=msg.stack_index, done_steps=len(self.done_ids))
        self._write_checkpoint("running")
        self._flush()
        if self.keyboard is not None and self.keyboard.pause_requested.is_set():
            self._pause_at_checkpoint()

    def _pause_at_checkpoint(self) -> None:
        self._stop_motor("paused")
        self._event("paused", reason="operator")
        self.operator.notify("paused: press r to resume, q to stop")
        while self.keyboard.pause_requested.is_set():
            if self.keyboard.stop_requested.is_set():
                raise KeyboardInterrupt
            self.clock.sleep(self.tick_s)
            if self.rig.accelerated:
                time.sleep(self.tick_s)
        self._event("resumed", reason="operator")

    def _write_checkpoint(self, status: str) -> None:
        if self.checkpoint_path is None:
            return
        doc = {
            "session": self.session,
            "status": status,
            "recording": self.recording,
            "protocol_path": self.cfg.path,
            "protocol": dict(self.cfg.raw),
            "done_steps": sorted(self.done_ids),
            "results": [r.to_dict() for r in self.previous_results + self.results],
        }
        tmp = self.checkpoint_path.with_name(self.checkpoint_path.name + ".tmp")
        tmp.write_text(json.dumps(doc, indent=1, allow_nan=False), encoding="utf-8")
        os.replace(tmp, self.checkpoint_path)


def _finite(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (np.floating,)):
        return _finite(float(v))
    return v


def _safe_int(v: Any) -> int:
    try:
        return int(v or 0)
    except (TypeError, ValueError):
        return 0


def _is_recorder(sink: Any) -> bool:
    """A recorder failure stops the run (safely); other sinks only warn."""
    return bool(getattr(sink, "required", False)) or type(sink).__name__ == "Recorder"
