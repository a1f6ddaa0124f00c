"""The TOB-characteristic plan (seed, Section 3.2) as a generator of plan messages.

For each disk stack: stop the motor, the operator changes the stack, the static WOB is checked,
then for each repeat and sweep direction every speed step is run (set speed, wait until
settled, average over whole revolutions, finish) with a checkpoint after each step and stack.
Step it by hand in tests: ``list(tob_plan(cfg))`` is a dry run.

The plan reacts to the engine's replies: the settle outcome and the measurement go into the
step's ``FinishStep``; a step cut short by a trip is finished as tripped (the engine has
already waited for the motor to stop and the hold-off); one cut short by a pause (a stale
device) is run again from its start. Steps are generated lazily (``iter_steps``).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Generator, Iterator
from typing import Any

from rig.config.plan import TobPlanConfig
from rig.plans.messages import (
    Abort,
    Average,
    ChangeStack,
    Checkpoint,
    CheckWob,
    FinishStep,
    Interrupted,
    Msg,
    SetSpeed,
    StartStep,
    StepSpec,
    StopMotor,
    WaitSettled,
)

Plan = Generator[Msg, Any, None]
#: A step (or a message between steps) is run again at most this many times after pauses.
MAX_RESTARTS = 5


def _sweep_indices(n_speeds: int, order: str, ascending: list[int]) -> Iterator[tuple[str, int]]:
    descending = ascending[::-1]
    if order == "ascending":
        yield from (("up", i) for i in ascending)
    elif order == "descending":
        yield from (("down", i) for i in descending)
    else:  # both: up, then back down without repeating the top speed
        yield from (("up", i) for i in ascending)
        yield from (("down", i) for i in descending[1:])


def sweep_length(cfg: TobPlanConfig) -> int:
    """Steps in one sweep of one stack."""
    n = len(cfg.speeds_rpm)
    return 2 * n - 1 if cfg.order == "both" else n


def total_steps(cfg: TobPlanConfig) -> int:
    """Steps of the whole protocol (without materialising them)."""
    return len(cfg.stacks) * cfg.repeats * sweep_length(cfg)


def plan_steps(cfg: TobPlanConfig) -> list[StepSpec]:
    """Every step of the protocol, in the order the plan runs them."""
    return list(iter_steps(cfg))


def iter_steps(cfg: TobPlanConfig, stack_index: int | None = None) -> Iterator[StepSpec]:
    """The steps of the protocol (of one stack), lazily, in the order the plan runs them."""
    ascending = sorted(range(len(cfg.speeds_rpm)), key=lambda i: cfg.speeds_rpm[i])
    per_stack = cfg.repeats * sweep_length(cfg)
    for stack in cfg.stacks:
        if stack_index is not None and stack.index != stack_index:
            continue
        k = stack.index * per_stack
        for repeat in range(cfg.repeats):
            for direction, i in _sweep_indices(len(cfg.speeds_rpm), cfg.order, ascending):
                rank = ascending.index(i)
                yield StepSpec(
                    step_index=k,
                    step_id=f"r{repeat}-s{stack.index:02d}-{direction}-{rank:02d}",
                    repeat=repeat,
                    stack=stack,
                    direction=direction,
                    speed_index=i,
                    speed_cmd_rpm=cfg.speeds_rpm[i],
                )
                k += 1


def tob_plan(cfg: TobPlanConfig, done: Collection[str] = ()) -> Plan:
    """The TOB plan; steps whose ``step_id`` is in ``done`` are skipped (resume)."""
    done = set(done)
    for stack in cfg.stacks:
        if all(s.step_id in done for s in iter_steps(cfg, stack.index)):
            continue
        yield from _again(StopMotor(reason="stack change"))
        yield from _again(ChangeStack(stack))
        yield from _again(CheckWob(stack))
        yield Checkpoint("stack", stack_index=stack.index)
        for step in iter_steps(cfg, stack.index):
            if step.step_id in done:
                continue
            yield from run_step(cfg, step)
            yield Checkpoint("step", step_id=step.step_id, stack_index=stack.index)
    yield from _again(StopMotor(reason="plan finished"))


def _again(msg: Msg) -> Generator[Msg, Any, Any]:
    """A message outside a step, sent again when a suspender cut it short (the engine counts
    the trips and aborts after too many); its reply."""
    for _ in range(MAX_RESTARTS + 1):
        reply = yield msg
        if not isinstance(reply, Interrupted):
            return reply
    yield Abort(f"{type(msg).__name__} interrupted {MAX_RESTARTS + 1} times")
    return None


def run_step(cfg: TobPlanConfig, step: StepSpec) -> Generator[Msg, Any, Any]:
    """One speed step: set the speed, wait until settled, average, finish. Run again from
    its start after a pause; finished as tripped after a trip. Returns the step's result."""
    for _ in range(MAX_RESTARTS + 1):
        yield StartStep(step)
        reply = yield SetSpeed(step, step.speed_cmd_rpm, cfg.ramp_rpm_per_s)
        settle = measurement = None
        if not isinstance(reply, Interrupted):
            reply = settle = yield WaitSettled(step)
        if not isinstance(reply, Interrupted):
            reply = measurement = yield Average(step)
        if not isinstance(reply, Interrupted):
            return (yield FinishStep(step, settle, measurement))
        if not reply.restart:
            return (yield FinishStep(step, trip=reply.trip))
    yield Abort(f"step {step.step_id} restarted {MAX_RESTARTS} times")
    return None


def estimate_step_s(cfg: TobPlanConfig, step: StepSpec, previous_rpm: float) -> float:
    """A rough simulated duration of a step (for the ETA): ramp, settle, averaging."""
    ramp = abs(step.speed_cmd_rpm - previous_rpm) / cfg.ramp_rpm_per_s
    settle = max(cfg.settle.min_s, cfg.settle.window_s * 2.0)
    rev_s = 60.0 / step.speed_cmd_rpm
    revs = max(cfg.averaging.min_revolutions, math.ceil(cfg.averaging.min_s / rev_s))
    average = min(cfg.averaging.max_s, revs * rev_s)
    return ramp + settle + average


def estimate_plan_s(cfg: TobPlanConfig, done: Collection[str] = ()) -> float:
    """A rough simulated duration of the plan (steps not in ``done``), stack changes included."""
    total = 0.0
    previous = 0.0
    stack_index = None
    for step in plan_steps(cfg):
        if step.stack.index != stack_index:
            stack_index = step.stack.index
            previous = 0.0
            total += cfg.wob_check.settle_s + cfg.wob_check.average_s + 2.0
        if step.step_id not in done:
            total += estimate_step_s(cfg, step, previous)
        previous = step.speed_cmd_rpm
    return total
