"""The TOB-characteristic plan (seed, Section 3.2) as a generator of plan messages.

For each disk stack: stop the motor, the operator changes the stack, the static WOB is checked,
then for each repeat and sweep direction every speed step is run (set speed, wait until
settled, average over whole revolutions, finish) with a checkpoint after each step and stack.
Step it by hand in tests: ``list(tob_plan(cfg))`` is a dry run.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Generator, Iterator
from typing import Any

from rig.config.plan import TobPlanConfig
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
    StopMotor,
    WaitSettled,
)

Plan = Generator[Msg, Any, None]


def _sweep_indices(n_speeds: int, order: str, ascending: list[int]) -> Iterator[tuple[str, int]]:
    descending = ascending[::-1]
    if order == "ascending":
        yield from (("up", i) for i in ascending)
    elif order == "descending":
        yield from (("down", i) for i in descending)
    else:  # both: up, then back down without repeating the top speed
        yield from (("up", i) for i in ascending)
        yield from (("down", i) for i in descending[1:])


def plan_steps(cfg: TobPlanConfig) -> list[StepSpec]:
    """Every step of the protocol, in the order the plan runs them."""
    ascending = sorted(range(len(cfg.speeds_rpm)), key=lambda i: cfg.speeds_rpm[i])
    steps: list[StepSpec] = []
    for stack in cfg.stacks:
        for repeat in range(cfg.repeats):
            for direction, i in _sweep_indices(len(cfg.speeds_rpm), cfg.order, ascending):
                rank = ascending.index(i)
                steps.append(
                    StepSpec(
                        step_index=len(steps),
                        step_id=f"r{repeat}-s{stack.index:02d}-{direction}-{rank:02d}",
                        repeat=repeat,
                        stack=stack,
                        direction=direction,
                        speed_index=i,
                        speed_cmd_rpm=cfg.speeds_rpm[i],
                    )
                )
    return steps


def tob_plan(cfg: TobPlanConfig, done: Collection[str] = ()) -> Plan:
    """The TOB plan; steps whose ``step_id`` is in ``done`` are skipped (resume)."""
    done = set(done)
    steps = [s for s in plan_steps(cfg) if s.step_id not in done]
    for stack in cfg.stacks:
        stack_steps = [s for s in steps if s.stack.index == stack.index]
        if not stack_steps:
            continue
        yield StopMotor(reason="stack change")
        yield ChangeStack(stack)
        yield CheckWob(stack)
        yield Checkpoint("stack", stack_index=stack.index)
        for step in stack_steps:
            yield StartStep(step)
            yield SetSpeed(step, step.speed_cmd_rpm, cfg.ramp_rpm_per_s)
            yield WaitSettled(step)
            yield Average(step)
            yield FinishStep(step)
            yield Checkpoint("step", step_id=step.step_id, stack_index=stack.index)
    yield StopMotor(reason="plan finished")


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
