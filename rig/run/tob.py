"""The TOB experiment on the run engine: the handlers of its plan messages (``rig.plans.tob``)
and :class:`TobRunner`, which wires them, the suspenders and the trip policy of a protocol
into a :class:`rig.run.engine.RunEngine`.

The handlers buffer the samples of the step (dynamometer, encoders, LVDT), judge steady state
and average over whole bit revolutions (``rig.plans.steady``), check the static WOB after a
disk change and write the per-step results, checkpoints and progress.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from rig.config.plan import TobPlanConfig
from rig.errors import SafetyError
from rig.plans.messages import (
    Average,
    ChangeStack,
    Checkpoint,
    CheckWob,
    FinishStep,
    Msg,
    SetSpeed,
    StartStep,
    StepSpec,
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
from rig.run.engine import (
    STOPPED_RPM,
    AbortRun,
    RunEngine,
    Sinks,
    TripPolicy,
)
from rig.run.interlocks import Trip
from rig.run.operator import Operator, describe_stack
from rig.run.results import StepResult
from rig.run.suspenders import build_suspenders
from rig.run.tob_data import (
    RigHandle,
    RunSummary,
    SettleOutcome,
    StepMeasurement,
    WobCheck,
    _Series,
)
from rig.values import json_safe

RAD_S_TO_RPM = 60.0 / TWO_PI
#: Devices the experiment cannot run without (a stale one pauses the run).
REQUIRED_DEVICES = ("motor", "dynamometer", "top_encoder", "bottom_encoder", "lvdt")


class TobRunner:
    """Executes a TOB plan (see ``rig.plans.tob``) on a rig, through a ``RunEngine``."""

    def __init__(
        self,
        cfg: TobPlanConfig,
        rig: RigHandle,
        operator: Operator,
        *,
        session: str,
        sinks: Sinks | Sequence[Any] = (),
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
        self.operator = operator
        self.session = session
        self.progress = progress
        self.checkpoint_path = Path(checkpoint_path) if checkpoint_path else None
        self.recording = recording
        self.on_result = on_result
        self.previous_results = list(previous_results)
        self.results: list[StepResult] = []
        self.wob_checks: list[WobCheck] = []
        self.done_ids: set[str] = {r.step_id for r in self.previous_results}
        il = cfg.interlocks
        suspenders = build_suspenders(
            list(il.suspenders) if il.suspenders is not None else None, cfg.limits,
            devices=[d for d in REQUIRED_DEVICES if d in rig.drivers],
            stale_timeout_s=il.stale_timeout_s, fault_code=rig.motor.fault_code, file=cfg.path,
        )
        self.engine = RunEngine(
            rig.clock, rig.motor, drivers=rig.drivers, suspenders=suspenders,
            policy=TripPolicy(hold_off_s=il.hold_off_s, max_trips=il.max_trips_per_stack,
                              on_trip=il.on_trip, stop_timeout_s=il.stop_timeout_s,
                              resume_timeout_s=il.stale_timeout_s),
            operator=operator,
            sinks=sinks if isinstance(sinks, Sinks) else Sinks(required=list(sinks)),
            speed_range_rpm=(cfg.limits.speed_min_rpm, cfg.limits.speed_max_rpm),
            acceleration_rpm_per_s=cfg.limits.acceleration_rpm_per_s,
            required_devices=REQUIRED_DEVICES, keyboard=keyboard,
            accelerated=rig.accelerated, tick_s=tick_s,
        )
        self.clock = rig.clock
        # buffers: dyn (t, mz, fz), top/bottom (t, rpm, angle), lvdt (t, position, rx time)
        self.dyn = _Series()
        self.top = _Series()
        self.bottom = _Series()
        self.lvdt = _Series()
        self._unsubscribe: list[Callable[[], None]] = []
        self._step_started_s = 0.0
        self._ramp_s = 0.0
        self._last_stack: Any = None
        self._wob_before: tuple[float, float] | None = None
        handlers: dict[type, Callable[[Any], Any]] = {
            StartStep: self._start_step,
            SetSpeed: self._set_speed,
            WaitSettled: self._wait_settled,
            Average: self._average,
            FinishStep: self._finish_step,
            ChangeStack: self._change_stack,
            CheckWob: self._check_wob,
            Checkpoint: self._checkpoint,
        }
        for msg_type, handler in handlers.items():
            self.engine.register(msg_type, handler)
        self.engine.on_abort = self._on_abort
        self.engine.stop_ramp_rpm_per_s = cfg.ramp_rpm_per_s
        self._current_step: StepSpec | None = None

    def _on_abort(self, err: AbortRun) -> None:
        """A trip that aborts the run still finishes its step, as tripped."""
        if err.trip is not None and self._current_step is not None:
            self._finish_step(FinishStep(self._current_step, trip=err.trip))

    # ------------------------------------------------------------------ the run
    def run(self, plan: Iterable[Msg]) -> RunSummary:
        """Execute ``plan``; the motor ends at zero whatever happens (the engine's cleanup)."""
        self._subscribe()
        started = {"session": self.session, "protocol": self.cfg.path,
                   "resumed_steps": len(self.previous_results),
                   "operator": self.operator.name, "recording": self.recording}
        try:
            self.engine.run(plan, started=started, ended=self._counts)
        finally:
            self._unsubscribe_all()
            out = self.engine.outcome
            assert out is not None
            self.summary = RunSummary(
                session=self.session, status=out.status, reason=out.reason,
                results=self.previous_results + self.results, wob_checks=self.wob_checks,
                duration_sim_s=out.t1_s - out.t0_s, wall_s=out.wall_s, trips=out.trips,
                exit_code=out.exit_code,
            )
            try:
                self._write_checkpoint(out.status)
            except Exception as err:  # the run record is written; say so, do not mask
                import logging

                logging.getLogger("rig.run.tob").error("writing the checkpoint failed: %s", err)
        return self.summary

    def _counts(self) -> dict[str, Any]:
        results = self.previous_results + self.results
        return {"steps": len(results), "settled": sum(1 for r in results if r.settled),
                "tripped": sum(1 for r in results if r.tripped)}

    # ------------------------------------------------------------------ subscriptions
    def _subscribe(self) -> None:
        d = self.rig.drivers
        dyn_append = self.dyn.append

        def on_dyn(s: Any) -> None:
            dyn_append(s.t_s, s.mz_Nm, s.fz_N)

        def encoder_callback(series: _Series) -> Callable[[Any], None]:
            append = series.append

            def on_encoder(s: Any) -> None:
                append(s.t_s, s.speed_rad_s * RAD_S_TO_RPM, s.angle_rad)

            return on_encoder

        lv_append = self.lvdt.append

        def on_lvdt(s: Any) -> None:
            lv_append(s.t_s, s.position_m, s.rx_time_s)

        def batch_callback(series: _Series, a: str, b: str,
                           a_scale: float = 1.0) -> Callable[[Any], None]:
            """The columnar twin of the callbacks above (the same values, in order): the
            batch is queued (the decoder's float matrix itself, with the rows of ``t_s``,
            ``a`` and ``b``, found once per layout), and joined when the runner reads the
            series."""
            add, add_rows = series.add_batch, series.add_rows
            names = ("t_s", a, b)
            known: dict[int, tuple[Any, tuple[int, int, int] | None]] = {}

            def on_batch(batch: Any) -> None:
                rows = batch.rows()
                if rows is not None:
                    floats, _, layout = rows
                    entry = known.get(id(layout))
                    if entry is None or entry[0] is not layout:  # (held: its id is not reused)
                        entry = known[id(layout)] = (layout, _float_rows(layout, names))
                    if entry[1] is not None:
                        add_rows(floats, entry[1], a_scale)
                        return
                add(batch["t_s"], batch[a], batch[b], a_scale)

            return on_batch

        wiring = (
            ("dynamometer", on_dyn, batch_callback(self.dyn, "mz_Nm", "fz_N")),
            ("top_encoder", encoder_callback(self.top),
             batch_callback(self.top, "speed_rad_s", "angle_rad", RAD_S_TO_RPM)),
            ("bottom_encoder", encoder_callback(self.bottom),
             batch_callback(self.bottom, "speed_rad_s", "angle_rad", RAD_S_TO_RPM)),
            ("lvdt", on_lvdt, batch_callback(self.lvdt, "position_m", "rx_time_s")),
        )
        for name, callback, on_batch in wiring:
            driver = d.get(name)
            if driver is not None:
                self._unsubscribe.append(driver.subscribe(callback, on_batch=on_batch))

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

    # ------------------------------------------------------------------ steps
    def _start_step(self, msg: StartStep) -> None:
        step = msg.step
        self._current_step = step
        self._clear_buffers()
        self._step_started_s = self.clock.now()
        self.engine.context = {"step_id": step.step_id}
        self.engine.event(
            "step_started", step_id=step.step_id, step_index=step.step_index,
            stack_index=step.stack.index, speed_cmd_rpm=step.speed_cmd_rpm,
            direction=step.direction, repeat=step.repeat,
        )
        if self.progress is not None:
            self.progress.step_started(step)

    def _set_speed(self, msg: SetSpeed) -> None:
        self._ramp_s = abs(msg.speed_rpm - self.engine.current_rpm) / msg.ramp_rpm_per_s
        self.engine.set_speed(msg.speed_rpm, msg.ramp_rpm_per_s)
        self._step_started_s = self.clock.now()

    def _wait_settled(self, msg: WaitSettled) -> SettleOutcome:
        c = self.cfg.settle
        t_start = self._step_started_s
        first_check = t_start + self._ramp_s + c.min_s
        give_up = t_start + self._ramp_s + c.max_s
        wait = self.engine.wait
        wait(max(0.0, first_check - self.clock.now()))
        while True:
            now_s = self._latest_sample_time()
            since = now_s - 2.0 * c.window_s - 0.01
            dt, dmz, _ = self.dyn.tail(since)
            bt, brpm, _ = self.bottom.tail(since)
            check = check_settled(c, now_s, dt, dmz, bt, brpm)
            if check.settled or self.clock.now() >= give_up:
                outcome = SettleOutcome(check.settled, self.clock.now() - t_start, now_s)
                self.engine.event(
                    "step_settled", now_s, step_id=msg.step.step_id, settled=check.settled,
                    settle_time_s=outcome.settle_time_s,
                    **{k: json_safe(v) for k, v in check.to_dict().items() if k != "settled"},
                )
                return outcome
            wait(min(c.check_every_s, max(give_up - self.clock.now(), 1e-3)))

    def _latest_sample_time(self) -> float:
        for series in (self.bottom, self.dyn):
            last = series.last_t()
            if last is not None:
                return last
        return self.clock.now()

    def _average(self, msg: Average) -> StepMeasurement:
        a = self.cfg.averaging
        wait, tick = self.engine.wait, self.engine.tick_s
        # the window starts at the newest bottom-encoder sample: whole turns from its angle
        first = self.bottom.last()
        while first is None:
            wait(tick)
            first = self.bottom.last()
        t_start, _, angle0 = first
        target: int | None = None
        t_end: float
        while True:
            t_last, _, angle = self.bottom.last() or first
            revs = (angle - angle0) / TWO_PI
            if target is None and t_last - t_start >= a.min_s:
                # fixed once known: the turns made in min_s, rounded up, at least N
                bt, _, bang = self.bottom.tail(t_start)
                at_min = angle_at(bt, bang, t_start + a.min_s)
                turns = (at_min - angle0) / TWO_PI if at_min is not None else revs
                target = revolution_target(turns, a.min_revolutions)
            if target is not None and revs >= target:
                bt, _, bang = self.bottom.tail(t_start)
                crossing = revolution_crossing(bt, bang, angle0, target)
                if crossing is not None:
                    t_end, revolutions = crossing, float(target)
                    break
            if t_last - t_start >= a.max_s:
                t_end, revolutions = t_last, revs
                break
            # sleep until about when the target is reached (bounded), to keep checks rare
            rate = max(revs / max(t_last - t_start, 1e-6), 1e-6)
            goal = target if target is not None else max(a.min_revolutions, rate * a.min_s)
            guess = max((goal - revs) / rate, a.min_s - (t_last - t_start), tick)
            wait(min(guess, 1.0, a.max_s))
        # every device must have delivered samples up to the window's end
        wait(1.0, until=lambda: _reached(self.dyn, t_end) and _reached(self.top, t_end))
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
        frac = stick_fraction(trpm[tsel], brpm[bsel],
                              self.cfg.interlocks.stick_slip_speed_fraction)
        return StepMeasurement(
            window_start_s=t0, window_end_s=t1, revolutions=revolutions,
            tob_mean_Nm=tob.mean, tob_std_Nm=tob.std, tob_samples=tob.n,
            wob_mean_N=wob.mean, wob_std_N=wob.std, top_speed_mean_rpm=top.mean,
            bottom_speed_mean_rpm=bot.mean, bottom_speed_std_rpm=bot.std,
            rop_m_per_h=rop, stick_fraction=frac,
        )

    def _make_result(self, step: StepSpec, settle: SettleOutcome | None,
                     meas: StepMeasurement | None, trip: Trip | None) -> StepResult:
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
            tripped=trip is not None,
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

    def _finish_step(self, msg: FinishStep) -> StepResult:
        step = msg.step
        settle = msg.settle if isinstance(msg.settle, SettleOutcome) else None
        meas = msg.measurement if isinstance(msg.measurement, StepMeasurement) else None
        result = self._make_result(step, settle, meas, msg.trip)
        self.engine.context = {}
        self._current_step = None
        if step.step_id in self.done_ids:
            return result
        self.results.append(result)
        self.done_ids.add(step.step_id)
        self.engine.sinks.step_result(result.to_dict())
        self.engine.event(
            "step_done",
            result.window_end_s if math.isfinite(result.window_end_s) else None,
            step_id=step.step_id, tob_mean_Nm=json_safe(result.tob_mean_Nm),
            settled=result.settled, tripped=result.tripped, stick_slip=result.stick_slip,
        )
        if self.on_result is not None:
            self.on_result(result)
        if self.progress is not None:
            self.progress.step_done(step, result)
        return result

    # ------------------------------------------------------------------ stacks
    def _change_stack(self, msg: ChangeStack) -> None:
        rpm = self.rig.motor.speed_rpm()
        if rpm is None or abs(rpm) >= STOPPED_RPM:
            self.engine.stop_motor("stack change", self.cfg.ramp_rpm_per_s)
            rpm = self.rig.motor.speed_rpm()
            if rpm is None or abs(rpm) >= STOPPED_RPM:
                raise SafetyError(f"disk change refused: the motor is turning ({rpm} rpm)")
        self.rig.motor.disable()
        self._wob_before = None
        if self._last_stack is not None:  # Fz under the old stack, for the drift-free check
            mean, _ = self._static_fz()
            self._wob_before = (mean, self._last_stack.wob_nominal_N)
        stack = msg.stack
        self.engine.new_trip_group(f"stack {stack.index + 1}")
        self.operator.notify(f"put {describe_stack(stack)} on the BHA")
        if self.progress is not None:
            self.progress.stack_changed(stack)
        self.operator.change_stack(stack)
        self.engine.event("stack_changed", stack_index=stack.index, n_disks=stack.n_disks,
                          wob_nominal_N=stack.wob_nominal_N, operator=self.operator.name)
        self._last_stack = stack

    def _static_fz(self) -> tuple[float, float]:
        """Mean and std of the dynamometer Fz, motor stopped (after ``settle_s``)."""
        w = self.cfg.wob_check
        self.engine.wait(w.settle_s)
        self._clear_buffers()
        self.engine.wait(w.average_s)
        _, _, fz = self.dyn.arrays()
        if not fz.size:
            return math.nan, math.nan
        return float(fz.mean()), float(fz.std())

    def _check_wob(self, msg: CheckWob) -> WobCheck:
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
            ok = (math.isfinite(mean) and dev <= w.tolerance_fraction
                  and absolute_dev <= w.absolute_tolerance_fraction)
            accepted = ok
            if not ok:
                answer = self.operator.wob_check_failed(stack, mean)
                if answer == "retry":
                    self.engine.event("operator_note", text=f"WOB check retried ({mean:.1f} N)")
                    continue
                accepted = answer == "accept" or w.on_fail == "warn"
            check = WobCheck(stack.index, stack.n_disks, nominal, mean, std, dev,
                             absolute_dev, offset, ok, accepted)
            self.wob_checks.append(check)
            self.engine.event("wob_checked", **{k: json_safe(v) for k, v in asdict(check).items()})
            if not accepted:
                raise AbortRun(
                    f"static WOB {mean:.1f} N does not match {describe_stack(stack)}: "
                    f"{dev * 100:.1f} % off (tolerance {w.tolerance_fraction * 100:g} %), "
                    f"absolute {absolute_dev * 100:.1f} % off (tolerance "
                    f"{w.absolute_tolerance_fraction * 100:g} %)"
                )
            return check

    # ------------------------------------------------------------------ checkpoints
    def _checkpoint(self, msg: Checkpoint) -> None:
        self._write_checkpoint("running")
        self.engine.checkpoint(msg, done_steps=len(self.done_ids))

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


def _reached(series: _Series, t_s: float) -> bool:
    """Whether ``series`` has a sample at ``t_s`` or later."""
    last = series.last_t()
    return last is not None and last >= t_s


def _float_rows(layout: Any, names: tuple[str, str, str]) -> tuple[int, int, int] | None:
    """The float rows of ``names`` in a ``SampleBatch.from_rows`` layout, None unless all
    three are float rows."""
    found = [layout.get(name) for name in names]
    if any(f is None or f[0] != "f" for f in found):
        return None
    return found[0][1], found[1][1], found[2][1]
