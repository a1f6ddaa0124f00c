"""Plan messages: what a plan asks for. The run engine (``rig.run.engine``) decides how.

A plan is a generator of these messages; it never touches hardware (the bluesky pattern). The
engine sends back the reply of each message into the plan (``reply = yield msg``; see each
class). Any message cut short by a suspender (an interlock) gets :class:`Interrupted` as its
reply instead, once the motor has stopped and the hold-off has passed. Stepping a plan by
hand (``list(plan)``) sends None for every reply: a dry run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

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
class Interrupted:
    """The reply to a message a suspender cut short. The motor was quick-stopped, reported
    zero speed, every interlock condition was clear for the hold-off and the operator
    confirmed. ``trip`` is the ``rig.run.interlocks.Trip``; ``restart`` is True after a pause
    (run the step again), False after a trip (the step is tripped)."""

    trip: Any
    restart: bool = False


# ----------------------------------------------------------------- messages of any plan


@dataclass(frozen=True)
class SetMotorSpeed(Msg):
    """Command the motor speed (0: ramp to stop), ramping at ``ramp_rpm_per_s``. Reply: None."""

    speed_rpm: float
    ramp_rpm_per_s: float


@dataclass(frozen=True)
class Sleep(Msg):
    """Let ``duration_s`` pass (interlocks watched). Reply: False (not cut short)."""

    duration_s: float


@dataclass(frozen=True)
class ReadMotor(Msg):
    """Reply: the motor's actual speed in rpm (None before its first status frame)."""


@dataclass(frozen=True)
class Abort(Msg):
    """End the run now, safely (status aborted). No reply."""

    reason: str


# ----------------------------------------------------------------- messages of the TOB plan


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

    Reply: ``rig.run.tob.WobCheck``.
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
    """Wait until TOB and bottom speed are steady (settle criteria). Reply: ``rig.run.tob.SettleOutcome``."""

    step: StepSpec


@dataclass(frozen=True)
class Average(Msg):
    """Average over whole bit revolutions. Reply: ``rig.run.tob.StepMeasurement``."""

    step: StepSpec


@dataclass(frozen=True)
class FinishStep(Msg):
    """The step is over: its result is written (event ``step_done``) from the replies the plan
    got (``settle``, ``measurement``) or the ``trip`` that cut it short. Reply: the
    ``rig.run.results.StepResult``."""

    step: StepSpec
    settle: Any = None
    measurement: Any = None
    trip: Any = None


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
