"""Plan messages: what a plan asks for. The runner (``rig.run.runner``) decides how.

A plan is a generator of these messages; it never touches hardware (the bluesky pattern). The
runner sends back a reply for the messages that produce one (see each class).
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.config.plan import StackSpec


@dataclass(frozen=True)
class StepSpec:
    """One speed step of the plan. ``step_id`` is stable for a given protocol (used by resume)."""

    step_index: int  # position in the plan, 0-based, counting every step of the protocol
    step_id: str  # e.g. "r0-s03-up-07"
    repeat: int
    stack: StackSpec
    direction: str  # "up" | "down"
    speed_index: int  # index into the protocol's speeds_rpm
    speed_cmd_rpm: float


class Msg:
    """Base class of every plan message."""

    __slots__ = ()


@dataclass(frozen=True)
class StopMotor(Msg):
    """Bring the motor to zero (controlled ramp) and wait until it has stopped. Reply: None."""

    reason: str = "plan"


@dataclass(frozen=True)
class ChangeStack(Msg):
    """Motor stopped; the operator puts ``stack`` on the BHA (told its nominal kN). Reply: None."""

    stack: StackSpec


@dataclass(frozen=True)
class CheckWob(Msg):
    """Static WOB (dynamometer Fz, motor stopped, bit on rock) against nominal.

    Reply: ``rig.run.runner.WobCheck``.
    """

    stack: StackSpec


@dataclass(frozen=True)
class StartStep(Msg):
    """A step begins (event ``step_started``). Reply: None."""

    step: StepSpec


@dataclass(frozen=True)
class SetSpeed(Msg):
    """Command the top speed, ramping at ``ramp_rpm_per_s``. Reply: None."""

    step: StepSpec
    speed_rpm: float
    ramp_rpm_per_s: float


@dataclass(frozen=True)
class WaitSettled(Msg):
    """Wait until TOB and bottom speed are steady (settle criteria). Reply: ``SettleOutcome``."""

    step: StepSpec


@dataclass(frozen=True)
class Average(Msg):
    """Average over whole bit revolutions. Reply: ``rig.run.runner.StepMeasurement``."""

    step: StepSpec


@dataclass(frozen=True)
class FinishStep(Msg):
    """The step is over: the runner writes its result (event ``step_done``). Reply: the result."""

    step: StepSpec


@dataclass(frozen=True)
class Checkpoint(Msg):
    """A safe place to pause, and where a resumed run can start again. Reply: None."""

    label: str  # "step" | "stack"
    step_id: str | None = None
    stack_index: int | None = None


@dataclass(frozen=True)
class Note(Msg):
    """An operator note in the event log. Reply: None."""

    text: str
